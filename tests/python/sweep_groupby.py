"""The sweep's heatmap recomputed with pandas from the results Parquet export alone.

    python3 sweep_groupby.py RESULTS.parquet METRIC

Prints a JSON list, one object per (gamma, lambda_cos, variant, variance_weighted): the mean
over seeds of each seed's mean over scenes, the sample standard deviation over seeds and the
number of seeds. Only the export's own columns are used: no trial name is parsed.
"""

import json
import sys

import pandas as pd

path, metric = sys.argv[1], sys.argv[2]
frame = pd.read_parquet(path)
# Scene-level figures of the regularized trials: no frame, no query, not the baseline.
scene_rows = frame[frame["frame"].isna() & frame["query"].isna() & ~frame["baseline"]]
setting = ["gamma", "lambda_cos", "variant", "variance_weighted"]
per_seed = scene_rows.groupby(setting + ["seed"])[metric].mean().reset_index()
cells = per_seed.groupby(setting)[metric].agg(["mean", "std", "count"]).reset_index()
print(
    json.dumps(
        [
            {
                "gamma": float(row.gamma),
                "lambda_cos": float(row.lambda_cos),
                "variant": row.variant,
                "variance_weighted": bool(row.variance_weighted),
                "mean": float(row["mean"]),
                "std": None if pd.isna(row["std"]) else float(row["std"]),
                "n": int(row["count"]),
            }
            for _, row in cells.iterrows()
        ]
    )
)
