#!/usr/bin/env python3
"""File interop with Open3D (#14): clouds Open3D writes (PLY ascii and
binary, PCD ascii, binary and binary_compressed; points, colours, normals)
read back through scantag with the same values, and clouds scantag writes
(PLY ascii and binary, PCD ascii and binary) read by Open3D with the same
values. Points are compared exactly as float32 (against Open3D's own reading
of a file Open3D wrote: its ascii PLY keeps 6 digits), colours to half an
8-bit step, normals to 1e-6.

    python3 tests/open3d/interop.py [--bin target/debug/scantag]
"""
import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np

try:
    import open3d as o3d
except ImportError as e:
    print(f"FAIL: pip install open3d-cpu ({e})", file=sys.stderr)
    sys.exit(1)


def cloud(n, seed):
    rng = np.random.default_rng(seed)
    pc = o3d.geometry.PointCloud()
    pts = rng.uniform(-3, 3, (n, 3)).astype(np.float32).astype(np.float64)
    pc.points = o3d.utility.Vector3dVector(pts)
    # Colours on the 8-bit grid, as every format here stores them.
    pc.colors = o3d.utility.Vector3dVector(rng.integers(0, 256, (n, 3)) / 255.0)
    nrm = rng.normal(size=(n, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32).astype(np.float64)
    pc.normals = o3d.utility.Vector3dVector(nrm)
    return pc


def compare(what, a, b):
    pa, pb = np.asarray(a.points), np.asarray(b.points)
    if pa.shape != pb.shape:
        return f"{what}: {len(pb)} points, expected {len(pa)}"
    if not np.array_equal(pa.astype(np.float32), pb.astype(np.float32)):
        return f"{what}: points differ (max {np.abs(pa - pb).max():.3g})"
    if a.has_colors() != b.has_colors():
        return f"{what}: colours lost"
    if a.has_colors() and np.abs(np.asarray(a.colors) - np.asarray(b.colors)).max() > 0.5 / 255 + 1e-6:
        return f"{what}: colours differ (max {np.abs(np.asarray(a.colors) - np.asarray(b.colors)).max():.3g})"
    if a.has_normals() != b.has_normals():
        return f"{what}: normals lost"
    if a.has_normals() and np.abs(np.asarray(a.normals) - np.asarray(b.normals)).max() > 1e-6:
        return f"{what}: normals differ"
    return None


def scantag_convert(binary, src, dst, ascii_out):
    args = [binary, "preprocess", src, dst] + (["--ascii"] if ascii_out else [])
    r = subprocess.run(args, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(args)}: {r.stderr.strip()}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="target/debug/scantag")
    args = ap.parse_args()
    failures, checks = [], 0
    ref = cloud(500, 14)
    with tempfile.TemporaryDirectory() as tmp:
        # Open3D writes, scantag reads (and writes binary PLY, which Open3D
        # reads back for the comparison).
        for name, ascii_, compressed in [("o3d-ascii.ply", True, False), ("o3d-bin.ply", False, False),
                                         ("o3d-ascii.pcd", True, False), ("o3d-bin.pcd", False, False),
                                         ("o3d-compressed.pcd", False, True)]:
            src = os.path.join(tmp, name)
            assert o3d.io.write_point_cloud(src, ref, write_ascii=ascii_, compressed=compressed)
            dst = os.path.join(tmp, name + ".ours.ply")
            checks += 1
            try:
                scantag_convert(args.bin, src, dst, False)
                # Against Open3D's own reading of the file: its ascii PLY
                # writer keeps 6 significant digits, so the file, not `ref`,
                # is what both readers must agree on.
                problem = compare(f"Open3D {name} → scantag", o3d.io.read_point_cloud(src),
                                  o3d.io.read_point_cloud(dst))
            except RuntimeError as e:
                problem = str(e)
            failures += [problem] if problem else []
            print(f"{'FAIL' if problem else 'ok  '} Open3D {name} read by scantag" + (f": {problem}" if problem else ""))
        # scantag writes, Open3D reads.
        src = os.path.join(tmp, "o3d-bin.ply")
        for name, ascii_ in [("ours-ascii.ply", True), ("ours-bin.ply", False), ("ours-ascii.pcd", True), ("ours-bin.pcd", False)]:
            dst = os.path.join(tmp, name)
            checks += 1
            try:
                scantag_convert(args.bin, src, dst, ascii_)
                problem = compare(f"scantag {name} → Open3D", ref, o3d.io.read_point_cloud(dst))
            except RuntimeError as e:
                problem = str(e)
            failures += [problem] if problem else []
            print(f"{'FAIL' if problem else 'ok  '} scantag {name} read by Open3D" + (f": {problem}" if problem else ""))
    print(f"interop: {checks - len(failures)}/{checks} round trips with Open3D {o3d.__version__} match")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
