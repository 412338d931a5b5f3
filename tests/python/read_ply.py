"""Reads a binary little-endian 3DGS PLY with numpy alone (an independent reader of what the
worker writes): prints the vertex count and the mean band-0 colour, and fails when the body
is not exactly the header's vertex count of records.

    python3 tests/python/read_ply.py FILE.ply
"""
import sys

import numpy as np

TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4",
         "uint": "<u4", "float": "<f4", "double": "<f8", "float32": "<f4", "float64": "<f8",
         "uint8": "u1", "int32": "<i4", "uint32": "<u4"}


def main(path):
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    if header[0] != "ply" or header[1] != "format binary_little_endian 1.0":
        raise SystemExit(f"{path}: expected a binary little-endian PLY, got {header[:2]}")
    count, fields, in_vertex = 0, [], False
    for line in header[2:]:
        words = line.split()
        if words[0] == "element":
            in_vertex = words[1] == "vertex"
            if in_vertex:
                count = int(words[2])
            elif int(words[2]) != 0:
                raise SystemExit(f"{path}: unexpected element {words[1]}")
        elif words[0] == "property" and in_vertex:
            fields.append((words[2], TYPES[words[1]]))
    dtype = np.dtype(fields)
    body = data[end:]
    if len(body) != count * dtype.itemsize:
        raise SystemExit(f"{path}: body of {len(body)} bytes, expected {count} × {dtype.itemsize}")
    vertices = np.frombuffer(body, dtype=dtype, count=count)
    for name in ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                 "scale_0", "rot_0"):
        if name not in vertices.dtype.names:
            raise SystemExit(f"{path}: no vertex property {name}")
    colour = 0.5 + 0.28209479177387814 * np.stack(
        [vertices["f_dc_0"], vertices["f_dc_1"], vertices["f_dc_2"]], axis=1)
    if not np.isfinite(colour).all():
        raise SystemExit(f"{path}: non-finite colours")
    mean = colour.mean(axis=0)
    print(f"{count} {mean[0]:.4f} {mean[1]:.4f} {mean[2]:.4f}")


if __name__ == "__main__":
    main(sys.argv[1])
