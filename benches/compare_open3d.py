#!/usr/bin/env python3
"""Times scantag's preprocessing (criterion, `cargo bench --bench preprocess`)
and Open3D's on the same 300k-point cloud in the same run, and prints a
Markdown table of medians and ratios for BENCHMARKS.md.

The cloud is written by `scantag preprocess tests/data/anny_template.obj
--sample-surface 300000 --seed 1`, the same call the criterion bench makes
through the library, so both sides see identical points.

    python3 benches/compare_open3d.py            # needs open3d-cpu, a built release binary
"""
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import open3d as o3d

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def median_time(fn, repeats):
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def criterion_median(name):
    p = os.path.join(ROOT, "target", "criterion", "preprocess_300k", name, "new", "estimates.json")
    with open(p) as f:
        return json.load(f)["median"]["point_estimate"] * 1e-9


def main():
    subprocess.run(["cargo", "build", "--release", "--no-default-features", "--bin", "scantag"], cwd=ROOT, check=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "cloud.ply")
        subprocess.run(
            [os.path.join(ROOT, "target", "release", "scantag"), "preprocess",
             os.path.join(ROOT, "tests", "data", "anny_template.obj"), path,
             "--sample-surface", "300000", "--seed", "1"],
            check=True,
        )
        pc = o3d.io.read_point_cloud(path)
    pts = np.asarray(pc.points)
    assert len(pts) == 300000, len(pts)
    subprocess.run(["cargo", "bench", "--no-default-features", "--bench", "preprocess", "--", "--noplot"], cwd=ROOT, check=True)
    rows = []
    for s in [0.003, 0.01]:
        theirs = median_time(lambda: pc.voxel_down_sample(s), 20)
        ours = criterion_median(f"voxel_{s}")
        rows.append((f"voxel_down_sample s={s}", ours, theirs))
    theirs = median_time(lambda: pc.remove_statistical_outlier(20, 2.0), 10)
    rows.append(("remove_statistical_outlier k=20 std=2", criterion_median("outliers_k20_std2"), theirs))
    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    print(f"\nmachine: {platform.machine()}, {os.cpu_count()} cores, {cpu}; open3d {o3d.__version__}")
    print("| operation (300k points) | scantag median | Open3D median | Open3D / scantag |")
    print("|---|---|---|---|")
    for name, ours, theirs in rows:
        print(f"| {name} | {ours * 1e3:.2f} ms | {theirs * 1e3:.2f} ms | {theirs / ours:.2f}× |")


if __name__ == "__main__":
    sys.exit(main())
