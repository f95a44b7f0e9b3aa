#!/usr/bin/env python3
"""Regenerates the small mesh fixtures in tests/data/ from the committed Anny
model (assets/anny/). Needs only numpy; reads safetensors by hand (an 8-byte
little-endian header length, a JSON header, raw little-endian tensors).

    python3 tests/data/make_fixtures.py
"""
import json
import os
import struct

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MODEL = os.path.join(ROOT, "assets", "anny", "anny_anny_notoes_collapse10pc_f32.safetensors")
DTYPES = {"F32": np.float32, "F64": np.float64, "I64": np.int64, "I32": np.int32}


def load_safetensors(path, names):
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        base = 8 + n
        out = {}
        for name in names:
            meta = header[name]
            start, end = meta["data_offsets"]
            f.seek(base + start)
            buf = f.read(end - start)
            out[name] = np.frombuffer(buf, dtype=DTYPES[meta["dtype"]]).reshape(meta["shape"])
        return out


def main():
    t = load_safetensors(MODEL, ["template_vertices", "faces"])
    v, faces = t["template_vertices"], t["faces"]
    path = os.path.join(ROOT, "tests", "data", "anny_template.obj")
    with open(path, "w") as f:
        f.write("# Anny template mesh (notoes_collapse10pc), Apache-2.0, see assets/anny/LICENSE-NOTES.md\n")
        for p in v:
            f.write("v %r %r %r\n" % (float(p[0]), float(p[1]), float(p[2])))
        for tri in faces:
            f.write("f %d %d %d\n" % (tri[0] + 1, tri[1] + 1, tri[2] + 1))
    print(f"wrote {path}: {len(v)} vertices, {len(faces)} faces")


if __name__ == "__main__":
    main()
