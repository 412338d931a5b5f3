#!/usr/bin/env bash
# Seeds the fuzz corpora (fuzz/corpus/<target>/, not committed) from the real files of
# ../shared/data when that folder is there and from a small synthetic dataset made with the
# project's own worker: its PLY, COLMAP files, LangSplat features, labels, text embeddings,
# Parquet shards and manifests, and example REST bodies.
#
#   bash fuzz/seed.sh PATH_TO_NRGS_WORKER
set -euo pipefail
cd "$(dirname "$0")"
worker=$(realpath "$1")
corpus=corpus
mkdir -p "$corpus"
for target in ply npy npz colmap_bin colmap_txt cameras_json lerf_labels png_mask \
        text_embeddings shard manifest rest_bodies language_features; do
    mkdir -p "$corpus/$target"
done
add() { # TARGET FILE: a copy named by its content (so a second seeding adds nothing)
    local name
    name=$(sha1sum "$2" | cut -c1-16)
    cp "$2" "$corpus/$1/$name"
}

shared=../../shared/data
if [ -d "$shared" ]; then
    for ply in "$shared"/*.ply; do add ply "$ply"; done
    for npz in "$shared"/*.npz; do add npz "$npz"; done
    for label in "$shared"/lerf_ovs_labels/*/*.json; do add lerf_labels "$label"; done
else
    echo "no $shared: seeding from the synthetic dataset only"
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
store="$work/store"
"$worker" --threads 2 synth --store "$store" --dataset fuzz --gaussians 400 --train-views 3 \
    --test-views 1 --width 32 --height 24 >/dev/null
"$worker" --threads 2 stage lift --store "$store" --dataset fuzz --scene scene_000 >/dev/null
scene="$store/datasets/fuzz/scene_000"
add ply "$scene/point_cloud.ply"
for f in "$scene"/language_features/*_f.npy; do
    add npy "$f"
    s=${f%_f.npy}_s.npy
    add npy "$s"
    # language_features: one split byte (the _f file's share of the input), then both files.
    size_f=$(stat -c %s "$f")
    size_s=$(stat -c %s "$s")
    split=$(( 255 * size_f / (size_f + size_s) ))
    { printf "\\$(printf '%03o' "$split")"; cat "$f" "$s"; } >"$work/pair"
    add language_features "$work/pair"
done
for label in "$scene"/label/*.json; do add lerf_labels "$label"; done
# npz archives in gsplat's test layout (means3d, colors, viewmats, Ks, width, height), stored
# and deflated, and npy/npz files of the other dtypes and orders, written with numpy where it
# is installed: the real test_garden.npz is only in ../shared.
if python3 -c 'import numpy' 2>/dev/null; then
    python3 - "$work/numpy" <<'PY'
import os, sys
import numpy as np
out = sys.argv[1]
os.makedirs(out)
rng = np.random.default_rng(0)
n, views = 16, 2
viewmats = np.tile(np.eye(4, dtype=np.float32), (views, 1, 1))
viewmats[:, 2, 3] = 4.0
ks = np.tile(np.array([[60, 0, 32], [0, 60, 24], [0, 0, 1]], dtype=np.float32), (views, 1, 1))
garden = dict(
    means3d=rng.uniform(-1, 1, (n, 3)).astype(np.float32),
    colors=rng.integers(0, 256, (n, 3), dtype=np.uint8),
    viewmats=viewmats, Ks=ks, width=np.array(64), height=np.array(48))
np.savez(f"{out}/garden.npz", **garden)
np.savez_compressed(f"{out}/garden_deflated.npz", **garden)
others = {
    "f64": rng.normal(size=(3, 4)), "f16": rng.normal(size=5).astype(np.float16),
    "i16": np.arange(-4, 4, dtype=np.int16), "u32": np.arange(6, dtype=np.uint32).reshape(2, 3),
    "bool": np.array([True, False, True]), "big": np.arange(4, dtype=">f4"),
    "fortran": np.asfortranarray(np.arange(6, dtype=np.float32).reshape(2, 3)),
    "empty": np.zeros((0, 3), dtype=np.float32), "scalar": np.array(7, dtype=np.int64),
}
np.savez(f"{out}/dtypes.npz", **others)
for name, array in others.items():
    np.save(f"{out}/{name}.npy", array)
PY
    for f in "$work"/numpy/*.npz; do add npz "$f"; done
    for f in "$work"/numpy/*.npy; do add npy "$f"; done
else
    echo "no numpy for python3: the npz corpus has only ../shared's archive, if any"
fi
for f in "$scene"/sparse/0/*.txt; do [ -f "$f" ] && add colmap_txt "$f"; done
if [ -f "$scene/sparse/0/cameras.bin" ]; then
    c="$scene/sparse/0/cameras.bin"
    i="$scene/sparse/0/images.bin"
    size_c=$(stat -c %s "$c")
    size_i=$(stat -c %s "$i")
    split=$(( 255 * size_c / (size_c + size_i) ))
    { printf "\\$(printf '%03o' "$split")"; cat "$c" "$i"; } >"$work/colmap"
    add colmap_bin "$work/colmap"
fi
[ -f "$scene/cameras.json" ] && add cameras_json "$scene/cameras.json"
add text_embeddings "$store/datasets/fuzz/text_embeddings.parquet"
find "$store/artifacts" -name manifest.json | while read -r m; do add manifest "$m"; done
find "$store/artifacts" -name '*.parquet' | head -n 8 | while read -r p; do add shard "$p"; done
find "$store" -name '*.png' | head -n 8 | while read -r p; do add png_mask "$p"; done

bodies=(
    '{"dataset": "synth", "grid": {"gamma": [0, 3], "lambda_cos": [0.5, 1]}, "seeds": [0, 1]}'
    '{"dataset": "synth", "scenes": {"only": ["scene_000"]}, "trials": [{"name": "a", "params": {"epochs": 3, "hidden_width": 64}}]}'
    '{"dataset": "synth", "baseline": false, "lift": {"feature_dim": 4, "precision": "f32"}, "evaluate": {"box_filter_size": 10}}'
    '{"name": "synth", "scenes": 2, "params": {"preset": "tiny", "num_gaussians": 3000}}'
    '{"name": "w", "threads": 1, "stages": ["ingest", "lift"]}'
    '{"worker_id": "worker-0", "wait_ms": 100}'
    '{"lease_token": "abc", "done": 1, "total": 4, "message": "reading"}'
    '{"lease_token": "abc", "manifest_key": "artifacts/d/s/gaussians/k/manifest.json", "metrics": [{"metric": "miou", "value": 0.5}]}'
    '{"lease_token": "abc", "error": "boom", "retryable": true}'
)
for i in "${!bodies[@]}"; do
    printf '%s' "${bodies[$i]}" >"$work/body$i.json"
    add rest_bodies "$work/body$i.json"
done
# Our cameras.json and COLMAP's text files, written here (the synthetic dataset has neither).
cat >"$work/cameras.json" <<'JSON'
{"cameras": [{"name": "frame_00001", "width": 64, "height": 48, "fx": 60.0, "fy": 60.0,
  "cx": 32.0, "cy": 24.0, "split": "train", "world_to_camera": [[1, 0, 0, 0], [0, 1, 0, 0],
  [0, 0, 1, 4], [0, 0, 0, 1]]}]}
JSON
add cameras_json "$work/cameras.json"
printf '# Camera list\n1 PINHOLE 64 48 60 61 30 20\n2 SIMPLE_RADIAL 64 48 60 32 24 0.01\n' \
    >"$work/cameras.txt"
add colmap_txt "$work/cameras.txt"
printf '# Image list\n1 1 0 0 0 0 0 4 1 frame_00001.jpg\n10.5 20.5 -1\n2 0.7071 0 0.7071 0 1 0 4 2 frame_00002.jpg\n\n' \
    >"$work/images.txt"
add colmap_txt "$work/images.txt"

for target in "$corpus"/*; do
    echo "$(basename "$target"): $(find "$target" -type f | wc -l) seeds"
done
