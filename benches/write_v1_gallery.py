#!/usr/bin/env python3
"""Writes a v1 gallery file (JSON entry records, as scantag wrote before
#16) from JSON Lines of entries, so the daemon-load comparison can load the
same 1M entries into a build of the old main, which reads only v1.

    python3 benches/write_v1_gallery.py entries.jsonl X,Z_R,Z_E,Z_I out.gallery

Layout (src/gallery/store.rs): b"STAGGALL", u16 version 1, u16 minimum
readable 1, records (kind u8, len u32 LE, bytes): 1 dims JSON, 2 one entry
JSON each, 0xFF end (CRC-32 of every byte before it, u64 entry count).
Standard library only.
"""

import json
import struct
import sys
import zlib


def main() -> None:
    src, dims, out = sys.argv[1], sys.argv[2], sys.argv[3]
    x, z_r, z_e, z_i = (int(v) for v in dims.split(","))
    crc = 0
    n = 0
    with open(out, "wb") as f:

        def put(b: bytes) -> None:
            nonlocal crc
            crc = zlib.crc32(b, crc)
            f.write(b)

        def record(kind: int, body: bytes) -> None:
            put(struct.pack("<BI", kind, len(body)))
            put(body)

        put(b"STAGGALL" + struct.pack("<HH", 1, 1))
        record(1, json.dumps({"x": x, "z_r": z_r, "z_e": z_e, "z_i": z_i}).encode())
        with open(src) as lines:
            for line in lines:
                if line.strip():
                    e = json.loads(line)
                    e.setdefault("metadata", None)
                    e.setdefault("source", "")
                    record(2, json.dumps(e, separators=(",", ":")).encode())
                    n += 1
        end = struct.pack("<IQ", crc & 0xFFFFFFFF, n)
        f.write(struct.pack("<BI", 0xFF, len(end)) + end)
    print(json.dumps({"out": out, "entries": n}))


if __name__ == "__main__":
    main()
