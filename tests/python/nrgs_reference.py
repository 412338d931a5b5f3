#!/usr/bin/env python3
"""An independent PyTorch implementation of the regularize stage (paper §Neural Regularization,
Eq. 6-8; docs/protocol.md §5), to tell "our implementation is wrong" from "the method does not
help on this data" (docs/benchmarks.md §Reference).

Written from the paper and docs/protocol.md, not from the Rust code. It reads what the stage
exported (NRGS_TRAINING_EXPORT=DIR: config, encoded inputs, weights p_i, initial weights,
batch order; worker/src/nrgs/replay.rs), the lifted targets from the lifted artifact's shards in
a local store, trains the same residual MLP with AdamW and the cosine schedule on the same
batches, compares its per-epoch loss with the Rust run's training log, recomputes the weights
p_i of Eq. 7 from the lifted variance norms and compares them with the export, and writes a
regularized artifact that `nrgs-worker stage evaluate --features-manifest KEY` reads.

  NRGS_TRAINING_EXPORT=/tmp/export nrgs-worker stage regularize --store S --dataset D \
      --scene SC --gamma 3 --lambda-cos 1               # prints the regularized manifest key
  python3 tests/python/nrgs_reference.py --store S --export /tmp/export \
      --lifted LIFTED_MANIFEST_KEY --regularized REGULARIZED_MANIFEST_KEY [--threads 2]

Needs torch, numpy, pyarrow, safetensors (pip). Exit status 1 when an epoch's mean loss
differs by more than --tolerance (absolute, default 1e-3) or the weights p_i disagree.
"""
import argparse, hashlib, json, math, os, sys, time, uuid

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from safetensors.numpy import load_file


def read_levels(store, manifest):
    """Per level 1..3: (features N × D float32, variance norms N, S0 N) of a lifted artifact."""
    out = {}
    for shard in manifest["shards"]:
        table = pq.read_table(os.path.join(store, shard["key"]))
        level = int(shard["set"].split("_")[1])
        ids = table.column("id").to_numpy()
        feats = np.stack(table.column("feature").to_numpy(zero_copy_only=False)).astype(np.float32)
        var = table.column("variance_norm").to_numpy()
        s0 = table.column("weight_sum").to_numpy()
        out.setdefault(level, []).append((ids, feats, var, s0))
    levels = {}
    for level, parts in out.items():
        ids = np.concatenate([p[0] for p in parts])
        order = np.argsort(ids)
        feats = np.concatenate([p[1] for p in parts])[order]
        var = np.concatenate([p[2] for p in parts])[order]
        s0 = np.concatenate([p[3] for p in parts])[order]
        levels[level] = (feats, var, s0)
    return levels


def variance_weights(v, gamma):
    """Eq. 7: p = exp(−γ ṽ), ṽ the variance norm min-max normalized over the level's samples."""
    v = v.astype(np.float64)
    lo, hi = v.min(), v.max()
    return np.exp(-gamma * (v - lo) / (hi - lo + 1e-8)).astype(np.float32)  # ε of protocol §5


class ResidualMlp(torch.nn.Module):
    """Linear → ReLU; blocks h ← ReLU(h + B(ReLU(A h))); Linear to the feature (protocol §5)."""

    def __init__(self, input_dim, hidden, blocks, output_dim):
        super().__init__()
        self.input = torch.nn.Linear(input_dim, hidden)
        self.blocks = torch.nn.ModuleList(
            torch.nn.ModuleList([torch.nn.Linear(hidden, hidden), torch.nn.Linear(hidden, hidden)])
            for _ in range(blocks))
        self.output = torch.nn.Linear(hidden, output_dim)

    def load(self, tensors):
        with torch.no_grad():
            def put(layer, name):
                layer.weight.copy_(torch.from_numpy(tensors[f"{name}.weight"]))
                layer.bias.copy_(torch.from_numpy(tensors[f"{name}.bias"]))
            put(self.input, "input")
            for k, (a, b) in enumerate(self.blocks):
                put(a, f"block{k}.a")
                put(b, f"block{k}.b")
            put(self.output, "output")

    def forward(self, x):
        h = torch.relu(self.input(x))
        for a, b in self.blocks:
            h = torch.relu(h + b(torch.relu(a(h))))
        return self.output(h)


def loss_of(pred, target, p, lambda_cos, eps):
    """Eq. 8: mean over the batch of p_i (‖f − f̂‖² + λ_cos (1 − cos(f, f̂)))."""
    l2 = ((pred - target) ** 2).sum(1)
    norms = torch.clamp(pred.norm(dim=1) * target.norm(dim=1), min=eps)
    cos = (pred * target).sum(1) / norms
    return (p * (l2 + lambda_cos * (1.0 - cos))).mean()


def samples_input(inputs, order, with_level):
    x = inputs[order[:, 0]]
    if with_level:
        onehot = np.zeros((len(order), 3), np.float32)
        onehot[np.arange(len(order)), order[:, 1] - 1] = 1.0
        x = np.concatenate([x, onehot], 1)
    return x


def write_artifact(store, template, predicted, dim, tag):
    """A regularized artifact beside the Rust one: same location fields, a new cache key."""
    key_hash = hashlib.sha256((template["location"]["cache_key"] + tag).encode()).hexdigest()
    loc = dict(template["location"], cache_key=key_hash)
    prefix = f"artifacts/{loc['dataset']}/{loc['scene']}/{loc['kind']}/{key_hash}"
    attempt = uuid.uuid4().hex
    schema = pa.schema([
        pa.field("id", pa.uint32(), nullable=False),
        pa.field("level", pa.uint8(), nullable=False),
        pa.field("feature", pa.list_(pa.field("item", pa.float16(), nullable=False), dim), nullable=False),
    ], metadata={"nrgs.shard_kind": "regularized"})
    shards = []
    for level in (1, 2, 3):
        f = predicted[level].astype(np.float16)
        n = len(f)
        table = pa.Table.from_arrays([
            pa.array(np.arange(n, dtype=np.uint32)),
            pa.array(np.full(n, level, np.uint8)),
            pa.FixedSizeListArray.from_arrays(pa.array(f.reshape(-1)), dim),
        ], schema=schema)
        key = f"{prefix}/attempts/{attempt}/level_{level}-00000.parquet"
        os.makedirs(os.path.dirname(os.path.join(store, key)), exist_ok=True)
        pq.write_table(table, os.path.join(store, key), compression="zstd")
        data = open(os.path.join(store, key), "rb").read()
        shards.append({"set": f"level_{level}", "key": key, "row_start": 0, "num_rows": n,
                       "size_bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()})
    manifest = dict(template, location=loc, attempt_id=attempt, shards=shards, files=[],
                    summary=dict(template["summary"], reference="tests/python/nrgs_reference.py"))
    key = f"{prefix}/manifest.json"
    with open(os.path.join(store, key), "w") as out:
        json.dump(manifest, out, indent=1)
    return key


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", required=True, help="a local (folder) store")
    ap.add_argument("--export", required=True, help="the NRGS_TRAINING_EXPORT folder")
    ap.add_argument("--lifted", required=True, help="the lifted artifact's manifest key")
    ap.add_argument("--regularized", required=True, help="the Rust run's manifest key")
    ap.add_argument("--gamma", type=float, help="γ of the run (default: from its params)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--tolerance", type=float, default=1e-3, help="largest |loss difference| per epoch")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    cfg = json.load(open(os.path.join(a.export, "config.json")))
    rust = json.load(open(os.path.join(a.store, a.regularized)))
    params = rust["params"]
    lifted = read_levels(a.store, json.load(open(os.path.join(a.store, a.lifted))))
    inputs = np.load(os.path.join(a.export, "inputs.npy"))
    weights = np.load(os.path.join(a.export, "weights.npy"))
    ok = True

    # Eq. 7 from the lifted variance norms, over each level's samples (S0 > 0 ⇔ seen).
    gamma = a.gamma if a.gamma is not None else (params["gamma"] if params["variance_weighted"] else 0.0)
    for level in (1, 2, 3):
        feats, var, s0 = lifted[level]
        seen = s0 > 0
        p = variance_weights(var[seen], gamma)
        diff = np.abs(p - weights[level - 1][seen]).max()
        print(f"level {level}: p_i of {seen.sum()} samples, max |reference − export| = {diff:.2e}")
        ok &= diff < 1e-5

    predicted = {}
    for group in cfg["groups"]:
        name = group["name"]
        model = ResidualMlp(cfg["base_dim"] + (3 if cfg["with_level"] else 0), cfg["hidden_width"],
                            cfg["num_blocks"], cfg["dim"])
        model.load(load_file(os.path.join(a.export, name, "init.safetensors")))
        opt = torch.optim.AdamW(model.parameters(), lr=cfg["learning_rate"],
                                betas=(cfg["adamw"]["beta1"], cfg["adamw"]["beta2"]),
                                eps=cfg["adamw"]["eps"], weight_decay=cfg["weight_decay"])
        orders = np.load(os.path.join(a.export, name, "order.npy")).astype(np.int64)
        epochs, n, _ = orders.shape
        bs = cfg["batch_size"]
        steps_per_epoch = math.ceil(n / bs)
        total = max(steps_per_epoch * epochs, 1)
        final = cfg["final_learning_rate_fraction"]
        targets = {lvl: torch.from_numpy(lifted[lvl][0]) for lvl in (1, 2, 3)}
        w = torch.from_numpy(weights)
        rust_log = rust["summary"]["training_log"][name]
        step = 0
        print(f"{name}: {n} samples, {epochs} epochs, batch {bs}")
        for epoch in range(epochs):
            started = time.time()
            total_loss = 0.0
            for start in range(0, n, bs):
                batch = orders[epoch, start:start + bs]
                x = torch.from_numpy(samples_input(inputs, batch, cfg["with_level"]))
                levels = batch[:, 1]
                y = torch.empty((len(batch), cfg["dim"]))
                for lvl in (1, 2, 3):
                    m = levels == lvl
                    if m.any():
                        y[torch.from_numpy(m)] = targets[lvl][torch.from_numpy(batch[m, 0])]
                p = w[torch.from_numpy(levels - 1), torch.from_numpy(batch[:, 0])]
                progress = step / total
                lr = cfg["learning_rate"] * (final + (1 - final) * 0.5 * (1 + math.cos(math.pi * progress)))
                for g_ in opt.param_groups:
                    g_["lr"] = lr
                loss = loss_of(model(x), y, p, cfg["lambda_cos"], cfg["cosine_epsilon"])
                opt.zero_grad()
                loss.backward()
                opt.step()
                total_loss += loss.item()
                step += 1
            mean = total_loss / steps_per_epoch
            theirs = rust_log[epoch]["loss"]
            diff = abs(mean - theirs)
            rel = diff / max(abs(theirs), 1e-12)
            flag = "" if diff <= a.tolerance else "  <-- differs"
            print(f"  epoch {epoch:3d}: reference {mean:.6f}  rust {theirs:.6f}  |diff| {diff:.2e}  rel {rel:.2e}  ({time.time() - started:.1f} s){flag}")
            ok &= diff <= a.tolerance
        with torch.no_grad():
            for lvl in (1, 2, 3):
                if name != "shared" and name != f"level_{lvl}":
                    continue
                idx = np.stack([np.arange(cfg["num_gaussians"]), np.full(cfg["num_gaussians"], lvl)], 1)
                out = []
                for s in range(0, len(idx), 8192):
                    out.append(model(torch.from_numpy(samples_input(inputs, idx[s:s + 8192], cfg["with_level"]))).numpy())
                predicted[lvl] = np.concatenate(out)
    key = write_artifact(a.store, rust, predicted, cfg["dim"], "torch-reference")
    print(f"reference artifact: {key}")
    print("OK" if ok else "MISMATCH")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
