"""Compares the worker's GT masks with OpenCV's `fillPoly`, the filler LangSplat's evaluation
uses (coordinates truncated to int32, one polygon per call, ORed per category).

    python3 fill_check.py LABEL_JSON MASKS_DIR

MASKS_DIR holds `<category index>.npy` (H x W uint8), one per category in order of first
appearance in the label file. Prints one JSON object: per category the pixel counts of both
masks and how many pixels differ. Exits 1 if any pixel differs."""
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from langsplat_check import gt_annotations  # noqa: E402  (the same OpenCV fill as the check)

# category -> (mask, boxes), in order of first appearance in the label file
annotations = gt_annotations(sys.argv[1])

report, differing_total = [], 0
for index, (category, (theirs, _)) in enumerate(annotations.items()):
    ours = np.load(os.path.join(sys.argv[2], f"{index}.npy"))
    differing = int((ours != theirs).sum()) if ours.shape == theirs.shape else -1
    differing_total += abs(differing)
    entry = {"category": category, "ours": int(ours.sum()), "opencv": int(theirs.sum()),
             "differing": differing}
    if differing > 0:
        rows, cols = np.nonzero(ours != theirs)
        entry["first_differing_xy_ours"] = [[int(x), int(y), int(ours[y, x])]
                                            for y, x in zip(rows[:8], cols[:8])]
    report.append(entry)
print(json.dumps({"categories": report, "differing": differing_total}))
sys.exit(1 if differing_total else 0)
