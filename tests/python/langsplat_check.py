"""An independent check of the evaluate stage: recomputes LangSplat's LERF metrics with OpenCV
and NumPy from what `nrgs-worker stage evaluate --dump-relevancy DIR` wrote, and compares them
with the worker's own `results.json`.

    python3 langsplat_check.py DUMP_DIR LABEL_DIR [--box 30] [--majority 7] [--threshold 0.4]

DUMP_DIR holds `relevancy_<frame>_<query index>_<level>.npy` (raw relevancy, before any
filter), `gt_<frame>_<query index>.npy` and `results.json`; LABEL_DIR the LERF label files
(`<frame>.json`). The rules (PROTOCOL.md section 6) are written here again from the protocol, with
OpenCV doing what LangSplat's evaluation does with it: `cv2.fillPoly` for the GT polygons
(coordinates truncated to int32) and `cv2.filter2D` with a box kernel (default border,
reflect-101) for the mean filter.

Prints one JSON object: the number of pairs checked, the figures both ways, how many level
choices were near ties (see `choose`), and every disagreement (a (frame, category) pair of the
label files without exactly one row, a relevancy map that is not H x W float32, GT mask pixels,
chosen levels, IoU beyond 1e-6, hit). Exits 1 on any."""
import argparse
import json
import os
import sys

import cv2
import numpy as np

TIE = 1e-6


def gt_annotations(label_path):
    """category -> (mask, bboxes) as LangSplat builds them: the OR of the filled polygons."""
    with open(label_path) as handle:
        label = json.load(handle)
    height, width = label["info"]["height"], label["info"]["width"]
    annotations = {}
    for item in label["objects"]:
        polygon = item["segmentation"]
        if isinstance(polygon, str):
            polygon = json.loads(polygon)
        mask = np.zeros((height, width), dtype=np.uint8)
        cv2.fillPoly(mask, [np.asarray(polygon, dtype=np.int32)], 1)
        box = np.asarray(item["bbox"], dtype=np.float64).reshape(1, 4)
        category = item["category"]
        if category in annotations:
            previous, boxes = annotations[category]
            annotations[category] = (np.maximum(previous, mask), np.concatenate([boxes, box]))
        else:
            annotations[category] = (mask, box)
    return annotations


def mean_filter(image, size):
    kernel = np.ones((size, size), dtype=np.float64) / (size * size)
    return cv2.filter2D(image.astype(np.float32), -1, kernel)


def majority(mask, size):
    """A pixel is 1 iff its window has more ones than zeros; the window is LangSplat's
    rows max(0, i - r) .. min(i + r + 1, h - 1) (exclusive), columns likewise."""
    radius = size // 2
    height, width = mask.shape
    ones = np.zeros((height + 1, width + 1), dtype=np.int64)
    ones[1:, 1:] = np.cumsum(np.cumsum(mask.astype(np.int64), axis=0), axis=1)
    out = np.zeros_like(mask)
    for i in range(height):
        r0, r1 = max(0, i - radius), min(i + radius + 1, height - 1)
        for j in range(width):
            c0, c1 = max(0, j - radius), min(j + radius + 1, width - 1)
            if r1 <= r0 or c1 <= c0:
                continue
            count = ones[r1, c1] - ones[r0, c1] - ones[r1, c0] + ones[r0, c0]
            total = (r1 - r0) * (c1 - c0)
            out[i, j] = 1 if count > total - count else 0
    return out


def segment(raw, gt, args):
    """(score, IoU) of every level's raw map."""
    scores, ious = [], []
    for relevancy in raw:
        blended = 0.5 * (mean_filter(relevancy, args.box) + relevancy)
        scores.append(float(blended.max()))
        shifted = blended - blended.min()
        normalized = np.clip(shifted / (shifted.max() + 1e-9) * 2.0 - 1.0, 0.0, 1.0)
        mask = majority((normalized > args.threshold).astype(np.uint8), args.majority)
        union = np.logical_or(gt, mask).sum()
        ious.append(float(np.logical_and(gt, mask).sum() / union) if union else 0.0)
    return scores, ious


def localize(raw, boxes, args):
    """(score, hit) of every level's raw map."""
    scores, hits = [], []
    for relevancy in raw:
        filtered = mean_filter(relevancy, args.box)
        scores.append(float(filtered.max()))
        rows, cols = np.nonzero(filtered == filtered.max())
        hit = False
        for x1, y1, x2, y2 in boxes:
            inside = (cols >= min(x1, x2)) & (cols <= max(x1, x2))
            inside &= (rows >= min(y1, y2)) & (rows <= max(y1, y2))
            hit = hit or bool(inside.any())
        hits.append(hit)
    return scores, hits


def choose(scores, reported, levels):
    """The level LangSplat picks (argmax, first wins ties), unless the worker's pick scores
    within TIE of it here: OpenCV's filter2D convolves a 30 x 30 kernel through a DFT, whose
    rounding (~5e-8) can reorder levels whose maxima agree to that precision (saturated
    relevancy near 1), so such a pick is the same decision within float rounding."""
    best = int(np.argmax(scores))
    index = levels.index(reported) if reported in levels else -1
    if index >= 0 and scores[index] >= scores[best] - TIE:
        return index, index != best
    return best, False


def label_annotations(label_dir):
    """frame -> its `gt_annotations`, for every label file of the folder."""
    return {name[: -len(".json")]: gt_annotations(os.path.join(label_dir, name))
            for name in sorted(os.listdir(label_dir)) if name.endswith(".json")}


def coverage(results, annotations):
    """LangSplat scores every (frame, category) pair of every label file: each must have
    exactly one row, and no row may name a pair that no label has."""
    problems = []
    rows = {}
    for row in results:
        pair = (row["frame"], row["query"])
        rows[pair] = rows.get(pair, 0) + 1
    expected = {(frame, category) for frame, categories in annotations.items()
                for category in categories}
    for frame, query in sorted(expected - rows.keys()):
        problems.append({"frame": frame, "query": query, "row": "missing"})
    for (frame, query), count in sorted(rows.items()):
        if (frame, query) not in expected:
            problems.append({"frame": frame, "query": query, "row": "not in any label file"})
        elif count > 1:
            problems.append({"frame": frame, "query": query, "row": f"{count} rows"})
    return problems


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("dump")
    parser.add_argument("labels")
    parser.add_argument("--box", type=int, default=30)
    parser.add_argument("--majority", type=int, default=7)
    parser.add_argument("--threshold", type=float, default=0.4)
    parser.add_argument("--levels", type=int, nargs="+", default=[1, 2, 3])
    args = parser.parse_args()

    with open(os.path.join(args.dump, "results.json")) as handle:
        results = json.load(handle)
    annotations = label_annotations(args.labels)
    mismatches = coverage(results, annotations)
    ious_ours, ious_here, hits_ours, hits_here, near_ties = [], [], 0, 0, 0
    for row in results:
        frame, query, index = row["frame"], row["query"], row["query_index"]
        if query not in annotations.get(frame, {}):
            continue  # reported by coverage: no label has the pair
        gt, boxes = annotations[frame][query]
        dumped_gt = np.load(os.path.join(args.dump, f"gt_{frame}_{index}.npy"))
        if dumped_gt.shape != gt.shape or (dumped_gt != gt).any():
            differing = int((dumped_gt != gt).sum()) if dumped_gt.shape == gt.shape else -1
            mismatches.append({"frame": frame, "query": query, "gt_pixels_differing": differing})
        raw = [np.load(os.path.join(args.dump, f"relevancy_{frame}_{index}_{level}.npy"))
               for level in args.levels]
        for level, relevancy in zip(args.levels, raw):
            if relevancy.dtype != np.float32 or relevancy.shape != gt.shape:
                mismatches.append({"frame": frame, "query": query, "level": level,
                                   "relevancy": f"{relevancy.dtype} {relevancy.shape}, "
                                                f"expected float32 {gt.shape}"})
        seg_scores, ious = segment(raw, gt, args)
        loc_scores, hits = localize(raw, boxes, args)
        seg, seg_tie = choose(seg_scores, row["seg_level"], args.levels)
        loc, loc_tie = choose(loc_scores, row["loc_level"], args.levels)
        near_ties += int(seg_tie) + int(loc_tie)
        iou, hit = ious[seg], hits[loc]
        expected = {"seg_level": args.levels[seg], "loc_level": args.levels[loc], "hit": hit}
        for key, value in expected.items():
            if row[key] != value:
                mismatches.append({"frame": frame, "query": query, key: [row[key], value]})
        if abs(row["iou"] - iou) > 1e-6:
            mismatches.append({"frame": frame, "query": query, "iou": [row["iou"], iou]})
        ious_ours.append(row["iou"])
        ious_here.append(iou)
        hits_ours += int(row["hit"])
        hits_here += int(hit)
    pairs = max(len(results), 1)
    print(json.dumps({
        "pairs": len(results),
        "miou": [sum(ious_ours) / pairs, sum(ious_here) / pairs],
        "localization_accuracy": [hits_ours / pairs, hits_here / pairs],
        "near_ties": near_ties,
        "mismatches": mismatches,
    }, indent=1))
    sys.exit(1 if mismatches else 0)


if __name__ == "__main__":
    main()
