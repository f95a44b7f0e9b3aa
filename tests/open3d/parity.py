#!/usr/bin/env python3
"""Open3D parity check for scantag's preprocessing (issue #2).

For a set of clouds (uniform, clustered, a surface sample of a real mesh,
coordinates offset by 1e4, heavy duplicates, a single voxel, a thin slab, a
200k-point cloud) and voxel sizes from 1e-3 to 1e-1:

- `scantag preprocess --voxel S` equals Open3D's `voxel_down_sample(S)` as a
  set: same count, and a one-to-one matching with every coordinate within
  1e-5 relative (|a - b| <= 1e-5 * max(1, |b|));
- `scantag preprocess --outliers K,STD` keeps exactly the points Open3D's
  `remove_statistical_outlier(K, STD)` keeps (same points, same order);
- `scantag preprocess --points N --fps` picks exactly Open3D's
  `farthest_point_down_sample(N)` points (as a set: Open3D returns them in
  index order, scantag in pick order);
- where Open3D refuses a voxel too small for its 32-bit grid, scantag still
  works and matches a direct numpy computation of the same semantics;
- `scantag info MESH --self-intersections` lists exactly the face pairs
  Open3D's `get_self_intersecting_triangles()` lists, on posed Anny bodies
  (`scantag body --pose-seed S`) and random triangle soups.

Fails (exit 1) if Open3D is missing: it never skips.

    python3 tests/open3d/parity.py [--bin target/debug/scantag]
"""
import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile

import numpy as np

try:
    import open3d as o3d
except ImportError as e:  # never skip silently
    print(f"FAIL: open3d is not importable ({e}); install open3d-cpu==0.20.0", file=sys.stderr)
    sys.exit(1)
from scipy.spatial import cKDTree

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
REL_TOL = 1e-5


def write_ply(path, pts):
    pts = np.ascontiguousarray(pts, dtype="<f4")
    with open(path, "wb") as f:
        f.write(
            b"ply\nformat binary_little_endian 1.0\nelement vertex %d\n"
            b"property float x\nproperty float y\nproperty float z\nend_header\n" % len(pts)
        )
        f.write(pts.tobytes())


def read_ply(path):
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    n = int([l for l in header.splitlines() if l.startswith("element vertex")][0].split()[2])
    assert "property float x" in header and "binary_little_endian" in header
    return np.frombuffer(data[end : end + 12 * n], dtype="<f4").reshape(n, 3)


def read_obj(path):
    v, f = [], []
    for line in open(path):
        if line.startswith("v "):
            v.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            f.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    return np.array(v, dtype=np.float64), np.array(f, dtype=np.int64)


def sample_mesh(v, f, n, rng):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tri = rng.choice(len(f), size=n, p=area / area.sum())
    r1 = np.sqrt(rng.random(n))[:, None]
    r2 = rng.random(n)[:, None]
    return ((1 - r1) * a[tri] + r1 * (1 - r2) * b[tri] + r1 * r2 * c[tri]).astype(np.float32)


def clouds():
    rng = np.random.default_rng(20261212)
    v, f = read_obj(os.path.join(ROOT, "tests", "data", "anny_template.obj"))
    centres = rng.random((20, 3))
    clustered = (centres[rng.integers(0, 20, 60000)] + 0.02 * rng.standard_normal((60000, 3)))
    dup_base = rng.random((2000, 3)).astype(np.float32)
    out = {
        "uniform": rng.random((50000, 3)).astype(np.float32),
        "clustered": clustered.astype(np.float32),
        "anny_surface": sample_mesh(v, f, 80000, rng),
        "offset_1e4": (rng.random((40000, 3)) + 1e4).astype(np.float32),
        "duplicates": np.repeat(dup_base, 15, axis=0),
        "single_voxel": (0.5 + 1e-4 * rng.random((500, 3))).astype(np.float32),
        "thin_slab": np.column_stack(
            [rng.random(40000), rng.random(40000), 1e-5 * rng.random(40000)]
        ).astype(np.float32),
        "big_surface_200k": sample_mesh(v, f, 200000, rng),
    }
    return out


def o3d_cloud(pts):
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(pts.astype(np.float64))
    return pc


def run(binary, *args):
    r = subprocess.run([binary, "preprocess", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"scantag preprocess {' '.join(args)} failed: {r.stderr}")


def write_obj(path, v, f):
    with open(path, "w") as out:
        for p in v:
            out.write("v %r %r %r\n" % tuple(float(x) for x in p))
        for t in f:
            out.write("f %d %d %d\n" % tuple(int(i) + 1 for i in t))


def self_intersection_meshes(binary, tmp):
    """Posed Anny bodies (some cross themselves) and random triangle soups."""
    out = {}
    for seed in [None, 1, 4, 7, 11, 19, 23, 42]:
        path = os.path.join(tmp, f"body-{seed}.obj")
        extra = [] if seed is None else ["--pose-seed", str(seed)]
        r = subprocess.run([binary, "body", path, *extra], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"scantag body failed: {r.stderr}")
        out[f"body-{'rest' if seed is None else seed}"] = path
    rng = np.random.default_rng(5)
    for n in [30, 200]:
        v = rng.uniform(-1, 1, (n * 3 // 2, 3)).astype(np.float32)
        f = np.array([rng.choice(len(v), 3, replace=False) for _ in range(n)])
        path = os.path.join(tmp, f"soup-{n}.obj")
        write_obj(path, v, f)
        out[f"soup-{n}"] = path
    return out


def check_self_intersections(binary, tmp):
    """scantag info --self-intersections vs Open3D get_self_intersecting_triangles."""
    failures, checks = [], 0
    for name, path in self_intersection_meshes(binary, tmp).items():
        r = subprocess.run([binary, "info", path, "--self-intersections"], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"scantag info failed: {r.stderr}")
        ours = {tuple(p) for p in json.loads(r.stdout)["self_intersecting"]}
        v, f = read_obj(path)
        # Both read the same decimal text; scantag keeps f32, so give
        # Open3D the same f32 values.
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(v.astype(np.float32).astype(np.float64)),
            o3d.utility.Vector3iVector(f.astype(np.int32)),
        )
        theirs = {tuple(sorted(map(int, p))) for p in np.asarray(mesh.get_self_intersecting_triangles())}
        checks += 1
        same = ours == theirs
        print(f"selfx    {name:18s} faces={len(f):5d} pairs {len(ours):5d} (open3d {len(theirs):5d}) {'ok' if same else 'FAIL'}")
        if not same:
            failures.append(f"self-intersections {name}: only ours {sorted(ours - theirs)[:5]}, only open3d {sorted(theirs - ours)[:5]}")
    return failures, checks


def match_sets(ours, theirs):
    """One-to-one matching within the relative tolerance; returns max rel error or None."""
    if len(ours) != len(theirs):
        return None, f"count {len(ours)} vs Open3D {len(theirs)}"
    if len(ours) == 0:
        return 0.0, ""
    tree = cKDTree(theirs)
    d, j = tree.query(ours.astype(np.float64))
    if len(np.unique(j)) != len(j):
        return None, "matching is not one-to-one"
    err = np.abs(ours.astype(np.float64) - theirs[j]) / np.maximum(1.0, np.abs(theirs[j]))
    m = float(err.max())
    return (m, "") if m <= REL_TOL else (None, f"max relative error {m:.3g} > {REL_TOL}")


def numpy_voxel_reference(pts, s):
    """Open3D's semantics computed directly with 64-bit keys (for grids Open3D refuses)."""
    p = pts.astype(np.float64)
    anchor = p.min(axis=0) - s * 0.5
    keys = np.floor((p - anchor) / s).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    sums = np.zeros((inv.max() + 1, 3))
    np.add.at(sums, inv, p)
    return sums / np.bincount(inv)[:, None]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "debug", "scantag"))
    args = ap.parse_args()
    print(f"open3d {o3d.__version__}, scantag binary {args.bin}")
    failures, checks = [], 0
    with tempfile.TemporaryDirectory() as tmp:
        for name, pts in clouds().items():
            src = os.path.join(tmp, f"{name}.ply")
            write_ply(src, pts)
            pc = o3d_cloud(pts)
            for s in [1e-3, 3e-3, 1e-2, 3e-2, 1e-1]:
                dst = os.path.join(tmp, f"{name}_v.ply")
                run(args.bin, src, dst, "--voxel", repr(s))
                ours = read_ply(dst)
                theirs = np.asarray(pc.voxel_down_sample(s).points)
                m, why = match_sets(ours, theirs)
                checks += 1
                status = "ok" if m is not None else "FAIL"
                print(f"voxel    {name:18s} s={s:<6g} n={len(pts):6d} -> {len(ours):6d} (open3d {len(theirs):6d}) {status} {why or f'max rel err {m:.2e}'}")
                if m is None:
                    failures.append(f"voxel {name} s={s}: {why}")
            for k, std in [(10, 1.0), (20, 2.0), (30, 0.5)]:
                dst = os.path.join(tmp, f"{name}_o.ply")
                try:
                    run(args.bin, src, dst, "--outliers", f"{k},{std}")
                    ours = read_ply(dst)
                except RuntimeError as e:
                    # Every point removed: scantag refuses to write an empty
                    # file (#14) and says so; Open3D must then keep none too.
                    if "left no points" not in str(e):
                        raise
                    ours = np.zeros((0, 3), dtype=pts.dtype)
                _, ind = pc.remove_statistical_outlier(k, std)
                theirs = pts[np.asarray(ind, dtype=np.int64)]
                same = ours.shape == theirs.shape and np.array_equal(ours, theirs)
                checks += 1
                print(f"outliers {name:18s} k={k:<2d} std={std:<3g} kept {len(ours):6d} (open3d {len(theirs):6d}) {'ok' if same else 'FAIL'}")
                if not same:
                    failures.append(f"outliers {name} k={k} std={std}: {len(ours)} vs {len(theirs)}")
            if len(pts) <= 60000 and name != "duplicates":
                n = 64
                dst = os.path.join(tmp, f"{name}_f.ply")
                run(args.bin, src, dst, "--points", str(n), "--fps")
                ours = read_ply(dst)
                theirs = np.asarray(pc.farthest_point_down_sample(n).points)
                # Open3D returns the picks in index order, we in pick order.
                srt = lambda a: a[np.lexsort(a.T[::-1])]
                same = np.array_equal(srt(ours.astype(np.float64)), srt(theirs))
                checks += 1
                print(f"fps      {name:18s} n={n} {'ok' if same else 'FAIL'}")
                if not same:
                    failures.append(f"fps {name}")
        # A voxel too small for Open3D's int grid: Open3D refuses, we must work.
        pts = clouds()["uniform"][:5000] * 10.0
        s = 1e-9
        src = os.path.join(tmp, "tiny.ply")
        write_ply(src, pts)
        refused = False
        try:
            o3d_cloud(pts).voxel_down_sample(s)
        except RuntimeError:
            refused = True
        dst = os.path.join(tmp, "tiny_v.ply")
        run(args.bin, src, dst, "--voxel", repr(s))
        m, why = match_sets(read_ply(dst), numpy_voxel_reference(pts, s))
        checks += 1
        print(f"voxel    tiny-grid s=1e-9: open3d {'refuses' if refused else 'accepts'}; scantag vs numpy {'ok' if m is not None else 'FAIL ' + why}")
        if m is None:
            failures.append(f"tiny voxel: {why}")
        f, c = check_self_intersections(args.bin, tmp)
        failures += f
        checks += c
    passed = checks - len(failures)
    print(f"open3d parity: {passed} passed, {len(failures)} failed")
    for f in failures:
        print("  FAIL", f)
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
