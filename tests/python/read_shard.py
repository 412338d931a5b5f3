"""Reads a Parquet shard written by the NRGS worker with pyarrow and prints what it found as
JSON, so that the Rust test can compare it with what it wrote. Any Parquet reader must be able
to read our shards; this is the check that one independent reader can."""
import json
import sys

import pyarrow.parquet as pq

table = pq.read_table(sys.argv[1])
feature = table.column("feature").combine_chunks()
print(json.dumps({
    "num_rows": table.num_rows,
    "fields": {field.name: str(field.type) for field in table.schema},
    "ids": table.column("id").to_pylist(),
    "first_feature": [float(v) for v in feature[0].values.to_pylist()],
    "last_feature": [float(v) for v in feature[len(feature) - 1].values.to_pylist()],
    "compression": pq.ParquetFile(sys.argv[1]).metadata.row_group(0).column(0).compression,
}))
