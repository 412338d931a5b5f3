#!/usr/bin/env python3
"""Makes a dataset's text_embeddings.parquet, the file the worker's evaluate stage reads.

Reads LERF-OVS label files (frame_XXXXX.json, released with LangSplat) and embeds, with
open_clip, every category they annotate (the queries, sorted) and the four canonical negatives
(object, things, stuff, texture). Writes one row per text, queries first:
  text       string
  role       string, "query" or "negative"
  embedding  fixed_size_list<float32>[dim], unit norm
zstd-compressed, with file metadata nrgs.encoder (which encoder made it) and nrgs.dim.
The format is the one worker/src/formats/text_embeddings.rs reads.

  python3 scripts/text_embeddings.py --labels DIR --out FILE
  python3 scripts/text_embeddings.py --labels DIR --store STORE --dataset NAME
      [--encoder openclip|standin] [--model ViT-B-16] [--pretrained laion2b_s34b_b88k]
      [--device cpu]

--labels DIR is LERF-OVS's label/ folder (DIR/<scene>/frame_XXXXX.json, one subfolder per
scene) or one scene's folder (DIR/frame_XXXXX.json); every .json there is read (other files,
such as the .jpg images beside them, are ignored) and must be a label file.
--store STORE --dataset NAME writes STORE/datasets/NAME/text_embeddings.parquet; STORE is a
local folder or a file:// URL (for an s3:// store, write with --out and copy the file to
datasets/NAME/text_embeddings.parquet).
The output appears whole or not at all (written beside it under a temporary name, then renamed).

The default encoder is open_clip ViT-B-16 laion2b_s34b_b88k, the model LangSplat's features
and evaluation use (512 values); it needs `pip install -r scripts/requirements.txt` and
downloads the weights on first use. --encoder standin writes deterministic pseudo-random unit
vectors seeded by SHA-256 of each text: NOT CLIP, for tests only (results made with it mean
nothing).
"""
import argparse
import hashlib
import json
import os
import re
import sys
import tempfile
import urllib.parse

CANONICAL_NEGATIVES = ["object", "things", "stuff", "texture"]  # schemas/src/stage.rs
FILE_NAME = "text_embeddings.parquet"
REQUIREMENTS = "pip install -r scripts/requirements.txt"
STANDIN_DIM = 512
STANDIN_ENCODER = "standin-sha256 (NOT CLIP; tests only)"
# schemas/src/ids.rs (validate_segment) and schemas/src/limits.rs (MAX_QUERY_CHARS).
NAME_PATTERN = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]*$")
MAX_NAME_CHARS = 128
MAX_QUERY_CHARS = 1024
UNIT_NORM_TOLERANCE = 1e-3  # worker/src/formats/text_embeddings.rs


class Failure(Exception):
    """An error for the user: printed as `error: ...`, exit status 1."""


def warn(message):
    print(f"WARNING: {message}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- labels


def label_files(folder):
    """The .json files of `folder` and of its subfolders (one level down), sorted."""
    if not os.path.isdir(folder):
        raise Failure(f"--labels {folder}: not a folder")
    found = []
    for entry in sorted(os.listdir(folder)):
        if entry.startswith("."):
            continue
        path = os.path.join(folder, entry)
        if os.path.isdir(path):
            for inner in sorted(os.listdir(path)):
                inner_path = os.path.join(path, inner)
                if (not inner.startswith(".") and inner.lower().endswith(".json")
                        and os.path.isfile(inner_path)):
                    found.append(inner_path)
        elif entry.lower().endswith(".json") and os.path.isfile(path):
            found.append(path)
    if not found:
        raise Failure(
            f"--labels {folder}: no label files found (expected {folder}/<scene>/frame_XXXXX.json, "
            f"LERF-OVS's label/ folder, or {folder}/frame_XXXXX.json)")
    return found


def categories_of(path):
    """The categories a LERF-OVS label file annotates; a Failure naming the file otherwise."""
    def refuse(problem):
        return Failure(f"{path}: not a LERF-OVS label file: {problem}")

    try:
        with open(path, "rb") as f:
            data = json.loads(f.read().decode("utf-8"))
    except OSError as error:
        raise Failure(f"{path}: cannot read: {error}") from None
    except (UnicodeDecodeError, ValueError) as error:
        raise refuse(f"not valid JSON ({error})") from None
    if not isinstance(data, dict):
        raise refuse(f"expected a JSON object with \"info\" and \"objects\", got {type(data).__name__}")
    missing = [key for key in ("info", "objects") if key not in data]
    if missing:
        keys = ", ".join(sorted(map(str, data))) or "none"
        raise refuse(f"expected keys \"info\" and \"objects\", missing {', '.join(missing)} "
                     f"(keys: {keys})")
    if not isinstance(data["info"], dict):
        raise refuse("\"info\" must be an object (name, width, height)")
    if not isinstance(data["objects"], list):
        raise refuse("\"objects\" must be a list")
    categories = []
    for index, item in enumerate(data["objects"]):
        if not isinstance(item, dict) or "category" not in item:
            raise refuse(f"object {index} must be an object with a \"category\"")
        category = item["category"]
        if not isinstance(category, str) or not 1 <= len(category) <= MAX_QUERY_CHARS:
            raise refuse(f"object {index}: expected a category of 1 to {MAX_QUERY_CHARS} "
                         f"characters, got {category!r:.80}")
        categories.append(category)
    return categories


def read_queries(folder):
    files = label_files(folder)
    queries = set()
    for path in files:
        queries.update(categories_of(path))
    if not queries:
        raise Failure(f"--labels {folder}: the {len(files)} label files annotate no objects")
    return files, sorted(queries)


# ---------------------------------------------------------------------------- encoders


def standin_embedding(text, dim, np):
    """A unit vector that depends only on `text`: SHA-256 in counter mode gives uniform
    32-bit numbers, Box-Muller makes them Gaussian (so the direction is uniform)."""
    seed = hashlib.sha256(text.encode("utf-8")).digest()
    count = dim + (dim % 2)
    stream = b"".join(hashlib.sha256(seed + block.to_bytes(4, "little")).digest()
                      for block in range((count * 4 + 31) // 32))
    words = np.frombuffer(stream[:count * 4], dtype="<u4").astype(np.float64)
    uniform = (words + 0.5) / 2.0**32  # in (0, 1)
    u1, u2 = uniform[0::2], uniform[1::2]
    radius = np.sqrt(-2.0 * np.log(u1))
    gauss = np.empty(count)
    gauss[0::2] = radius * np.cos(2.0 * np.pi * u2)
    gauss[1::2] = radius * np.sin(2.0 * np.pi * u2)
    gauss = gauss[:dim]
    return gauss / np.linalg.norm(gauss)


def encode_standin(texts, np):
    warn("--encoder standin: these embeddings are SHA-256 pseudo-random vectors, NOT CLIP. "
         "They exist for tests only; any evaluation made with this file is meaningless.")
    vectors = np.stack([standin_embedding(text, STANDIN_DIM, np) for text in texts])
    return vectors, STANDIN_ENCODER


def encode_openclip(texts, model_name, pretrained, device, np):
    missing = []
    try:
        import torch
    except ImportError:
        missing.append("torch")
    try:
        import open_clip
    except ImportError:
        missing.append("open_clip (package open_clip_torch)")
    if missing:
        raise Failure(f"the openclip encoder needs {' and '.join(missing)}, not installed: "
                      f"{REQUIREMENTS}")
    try:
        model, _, _ = open_clip.create_model_and_transforms(model_name, pretrained=pretrained,
                                                            device=device)
        tokenizer = open_clip.get_tokenizer(model_name)
    except Exception as error:  # unknown model, failed download, bad device, ...
        raise Failure(f"cannot load open_clip model {model_name} pretrained {pretrained} on "
                      f"{device}: {error} (the weights download on first use: this needs the "
                      f"network or a cached copy)") from None
    model.eval()
    chunks = []
    with torch.no_grad():
        for start in range(0, len(texts), 256):
            tokens = tokenizer(texts[start:start + 256]).to(device)
            chunks.append(model.encode_text(tokens).float().cpu().numpy().astype(np.float64))
    vectors = np.concatenate(chunks)
    norms = np.linalg.norm(vectors, axis=1, keepdims=True)
    if not np.all(np.isfinite(vectors)) or np.any(norms == 0):
        raise Failure(f"open_clip {model_name} gave a zero or non-finite embedding")
    return vectors / norms, f"open_clip {model_name} {pretrained}"


# ---------------------------------------------------------------------------- output


def output_path(args):
    if args.out is not None:
        return args.out
    store = args.store
    if store.startswith("s3://"):
        raise Failure(f"--store {store}: the script writes only local stores (a folder or a "
                      f"file:// URL); write the file with --out {FILE_NAME} and copy it to "
                      f"{store.rstrip('/')}/datasets/{args.dataset}/{FILE_NAME}")
    if store.startswith("file://"):
        rest = store[len("file://"):]
        if rest.startswith("/"):
            parsed = urllib.parse.urlparse(store)
            folder = urllib.parse.unquote(parsed.path)
        else:
            folder = rest
        if not folder:
            raise Failure(f"--store {store}: no folder in the URL")
    elif "://" in store:
        raise Failure(f"--store {store}: expected a folder path or a file:// URL (an s3:// "
                      f"store: write with --out and copy the file)")
    else:
        folder = store
    name = args.dataset
    if len(name) > MAX_NAME_CHARS or not NAME_PATTERN.match(name):
        raise Failure(f"--dataset {name!r}: a dataset name is 1 to {MAX_NAME_CHARS} letters, "
                      f"digits, '.', '_' and '-', not starting with '.'")
    return os.path.join(folder, "datasets", name, FILE_NAME)


def build_table(queries, vectors, encoder, pa, np):
    texts = queries + CANONICAL_NEGATIVES
    roles = ["query"] * len(queries) + ["negative"] * len(CANONICAL_NEGATIVES)
    values = np.ascontiguousarray(vectors, dtype=np.float32)
    rows, dim = values.shape
    norms = np.linalg.norm(values.astype(np.float64), axis=1)
    worst = float(np.max(np.abs(norms - 1.0)))
    if not np.all(np.isfinite(values)) or worst > UNIT_NORM_TOLERANCE:
        raise Failure(f"embeddings are not unit norm (worst |norm - 1| = {worst})")
    item = pa.field("item", pa.float32(), nullable=False)
    embedding_type = pa.list_(item, dim)
    flat = pa.array(values.reshape(-1), type=pa.float32())
    embedding = pa.Array.from_buffers(embedding_type, rows, [None], children=[flat])
    schema = pa.schema(
        [
            pa.field("text", pa.string(), nullable=False),
            pa.field("role", pa.string(), nullable=False),
            pa.field("embedding", embedding_type, nullable=False),
        ],
        metadata={
            "nrgs.encoder": encoder,
            "nrgs.dim": str(dim),
            "nrgs.made_by": "scripts/text_embeddings.py",
        },
    )
    return pa.Table.from_arrays(
        [pa.array(texts, type=pa.string()), pa.array(roles, type=pa.string()), embedding],
        schema=schema,
    ), dim


def write_atomically(table, path, pq):
    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as error:
        raise Failure(f"cannot create {folder}: {error}") from None
    if os.path.isdir(path):
        raise Failure(f"{path}: is a folder; expected a file path")
    try:
        handle, temporary = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp",
                                             dir=folder)
    except OSError as error:
        raise Failure(f"cannot write in {folder}: {error}") from None
    try:
        with os.fdopen(handle, "wb") as f:
            pq.write_table(table, f, compression="zstd")
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # mkstemp makes 0600; give the usual mode
        os.replace(temporary, path)
    except BaseException as error:
        try:
            os.unlink(temporary)
        except OSError:
            pass
        if isinstance(error, OSError):
            raise Failure(f"cannot write {path}: {error}") from None
        raise


# ---------------------------------------------------------------------------- main


def parse_args(argv):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--labels", required=True, metavar="DIR",
                        help="LERF-OVS label/ folder (DIR/<scene>/*.json) or one scene's folder")
    parser.add_argument("--out", metavar="FILE", help="the Parquet file to write")
    parser.add_argument("--store", metavar="URL",
                        help="a local store (folder or file:// URL); needs --dataset")
    parser.add_argument("--dataset", metavar="NAME",
                        help="writes <store>/datasets/NAME/text_embeddings.parquet")
    parser.add_argument("--encoder", choices=["openclip", "standin"], default="openclip",
                        help="openclip (default) or standin (NOT CLIP: tests only)")
    parser.add_argument("--model", default="ViT-B-16", help="open_clip model (default ViT-B-16)")
    parser.add_argument("--pretrained", default="laion2b_s34b_b88k",
                        help="open_clip weights (default laion2b_s34b_b88k)")
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    args = parser.parse_args(argv)
    if args.out is not None and (args.store is not None or args.dataset is not None):
        parser.error("give either --out FILE or --store URL --dataset NAME, not both")
    if args.out is None and (args.store is None or args.dataset is None):
        parser.error("give --out FILE, or --store URL with --dataset NAME")
    return args


def main(argv=None):
    args = parse_args(argv)
    try:
        import numpy as np
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as error:
        raise Failure(f"{error.name or error} is not installed: {REQUIREMENTS}") from None
    path = output_path(args)
    files, queries = read_queries(args.labels)
    texts = queries + CANONICAL_NEGATIVES
    if args.encoder == "standin":
        vectors, encoder = encode_standin(texts, np)
    else:
        vectors, encoder = encode_openclip(texts, args.model, args.pretrained, args.device, np)
    table, dim = build_table(queries, vectors, encoder, pa, np)
    write_atomically(table, path, pq)
    print(f"label files: {len(files)}")
    print(f"queries:     {len(queries)} (+ {len(CANONICAL_NEGATIVES)} negatives: "
          f"{', '.join(CANONICAL_NEGATIVES)})")
    print(f"dim:         {dim}")
    print(f"encoder:     {encoder}")
    print(f"wrote:       {path}")
    if args.encoder == "standin":
        warn("the file above holds stand-in embeddings (NOT CLIP; tests only).")


if __name__ == "__main__":
    try:
        main()
    except Failure as failure:
        print(f"error: {failure}", file=sys.stderr)
        sys.exit(1)
