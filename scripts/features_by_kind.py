#!/usr/bin/env python3
"""Per-Gaussian feature quality of lifted and regularized artifacts, split by kind of Gaussian.

Reads, for one synthetic scene of a local (folder) store:
  - the scene's ground truth written by `nrgs-worker calibrate --truth-out DIR`
    (DIR/<scene>/truth.npy: placement, boundary flag, node per level; nodes.json: names);
  - the dataset's text_embeddings.parquet;
  - artifact manifests given on the command line (a lifted one first, then regularized ones),
    and their level shards (pyarrow).
Prints, per artifact, level and kind of Gaussian (surface interior, surface on a boundary,
off-surface; pruned by the lift or not): the count, the median lift variance norm (lifted
artifact), the mean cosine of the feature with its own node's text, and how often that text is
the nearest of the scene's queries (rank-1). Gaussians whose node at a level has no query are
left out of the cosine figures.

  python3 scripts/features_by_kind.py --store DIR --dataset D --scene S --truth DIR \
      ARTIFACT_MANIFEST_KEY [ARTIFACT_MANIFEST_KEY ...] [--json]
"""
import argparse, json, os, sys
import numpy as np
import pyarrow.parquet as pq


def read_artifact(store, manifest_key):
    with open(os.path.join(store, manifest_key)) as f:
        manifest = json.load(f)
    levels = {}
    for shard in manifest["shards"]:
        table = pq.read_table(os.path.join(store, shard["key"]))
        levels.setdefault(shard["set"], []).append(table)
    out = {}
    for name, tables in levels.items():
        cols = {}
        for t in tables:
            for c in t.column_names:
                cols.setdefault(c, []).append(t.column(c))
        ids = np.concatenate([c.to_numpy() for c in cols["id"]])
        feats = np.concatenate([np.stack(c.to_numpy(zero_copy_only=False)).astype(np.float32)
                                for c in cols["feature"]])
        order = np.argsort(ids)
        entry = {"id": ids[order], "feature": feats[order]}
        for extra in ("variance_norm", "pruned", "num_views"):
            if extra in cols:
                entry[extra] = np.concatenate([c.to_numpy() for c in cols[extra]])[order]
        out[name] = entry
    return manifest, out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--scene", required=True)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("manifests", nargs="+")
    a = ap.parse_args()
    truth = np.load(os.path.join(a.truth, a.scene, "truth.npy"))
    names = json.load(open(os.path.join(a.truth, a.scene, "nodes.json")))
    texts = pq.read_table(os.path.join(a.store, "datasets", a.dataset, "text_embeddings.parquet")).to_pydict()
    text_cols = [k for k in texts if k not in ("text", "role", "query", "name")]
    name_key = "text" if "text" in texts else ("query" if "query" in texts else "name")
    emb_key = [k for k in texts if k.startswith("embed")][0]
    queries = {t: np.asarray(e, dtype=np.float32) for t, e, r in zip(texts[name_key], texts[emb_key], texts["role"]) if r == "query"}
    scene_queries = [n for n in dict.fromkeys(names) if n in queries]
    Q = np.stack([queries[n] for n in scene_queries])
    q_index = {n: i for i, n in enumerate(scene_queries)}
    placement, boundary = truth[:, 0].astype(int), truth[:, 1].astype(bool)
    kinds = {
        "interior": (placement == 0) & ~boundary,
        "boundary": (placement == 0) & boundary,
        "off-surface": placement == 1,
    }
    rows = []
    lifted_pruned = None
    for n, key in enumerate(a.manifests):
        manifest, levels = read_artifact(a.store, key)
        label = manifest.get("location", {}).get("kind", "") + ":" + key.split("/")[-2][:8]
        for level in (1, 2, 3):
            entry = levels[f"level_{level}"]
            f = entry["feature"]
            norms = np.linalg.norm(f, axis=1)
            if n == 0 and "pruned" in entry:
                lifted_pruned = entry["pruned"].astype(bool)
            node = truth[:, 1 + level].astype(int)
            has_query = np.array([(k >= 0 and names[k] in q_index) for k in node])
            own = np.array([q_index[names[k]] if h else -1 for k, h in zip(node, has_query)])
            cos = (f @ Q.T) / np.maximum(norms[:, None], 1e-12)
            for kind, mask in kinds.items():
                for pruned_name, pruned_mask in (("kept", ~lifted_pruned), ("pruned", lifted_pruned)):
                    m = mask & pruned_mask & has_query
                    if m.sum() == 0:
                        continue
                    own_cos = cos[m, own[m]]
                    rank1 = (cos[m].argmax(1) == own[m]).mean()
                    row = dict(artifact=key, level=level, kind=kind, lift=pruned_name, n=int(m.sum()),
                               own_cos=float(own_cos.mean()), rank1=float(rank1))
                    if "variance_norm" in entry:
                        row["variance_median"] = float(np.median(entry["variance_norm"][m]))
                        row["variance_q90"] = float(np.quantile(entry["variance_norm"][m], 0.9))
                    rows.append(row)
    if a.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"{'artifact':>10} {'lvl':>3} {'kind':>11} {'lift':>6} {'n':>7} {'own cos':>8} {'rank-1':>7} {'v q50':>7} {'v q90':>7}")
    for r in rows:
        print(f"{r['artifact'].split('/')[-2][:10]:>10} {r['level']:>3} {r['kind']:>11} {r['lift']:>6} {r['n']:>7} "
              f"{r['own_cos']:>8.3f} {r['rank1']:>7.3f} {r.get('variance_median', float('nan')):>7.3f} {r.get('variance_q90', float('nan')):>7.3f}")


if __name__ == "__main__":
    main()
