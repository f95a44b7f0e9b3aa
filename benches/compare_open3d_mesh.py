#!/usr/bin/env python3
"""Times scantag's triangle-mesh self-intersection query (criterion,
`cargo bench --bench spectrum -- self_intersections`) against Open3D's
`TriangleMesh.get_self_intersecting_triangles()` on the same posed Anny body
(2,454 faces; the bench writes it), in the same run, and prints a Markdown
row for BENCHMARKS.md.
(`tests/open3d/parity.py` checks that both list the same pairs.)

    python3 benches/compare_open3d_mesh.py     # needs open3d-cpu
"""
import json
import os
import platform
import statistics
import subprocess
import tempfile
import time

import numpy as np
import open3d as o3d

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main():
    with tempfile.TemporaryDirectory() as tmp:
        mesh_path = os.path.join(tmp, "posed.obj")
        env = dict(os.environ, SCANTAG_BENCH_WRITE_MESH=mesh_path)
        subprocess.run(
            ["cargo", "bench", "--no-default-features", "--bench", "spectrum", "--", "--noplot", "self_intersections"],
            cwd=ROOT, check=True, env=env,
        )
        mesh = o3d.io.read_triangle_mesh(mesh_path)
    # scantag reads the OBJ as f32; give Open3D the same values.
    mesh.vertices = o3d.utility.Vector3dVector(np.asarray(mesh.vertices).astype(np.float32).astype(np.float64))
    pairs = np.asarray(mesh.get_self_intersecting_triangles())
    ts = []
    for _ in range(7):
        t = time.perf_counter()
        mesh.get_self_intersecting_triangles()
        ts.append(time.perf_counter() - t)
    theirs = statistics.median(ts)
    est = os.path.join(ROOT, "target", "criterion", "body", "self_intersections_2454f", "new", "estimates.json")
    with open(est) as f:
        ours = json.load(f)["median"]["point_estimate"] * 1e-9
    print(f"\nmachine: {platform.machine()}, {os.cpu_count()} cores; open3d {o3d.__version__}; {len(pairs)} crossing pairs")
    print("| operation | scantag median | Open3D median | Open3D / scantag |")
    print("|---|---|---|---|")
    print(f"| self-intersecting triangles, posed Anny body (2,454 faces) | {ours * 1e3:.2f} ms | {theirs * 1e3:.1f} ms | {theirs / ours:.0f}× |")


if __name__ == "__main__":
    main()
