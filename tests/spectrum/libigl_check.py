#!/usr/bin/env python3
"""Spectra held to libigl + scipy (issue #3).

For real meshes — Anny bodies in several shapes and poses, written by
`scantag body` — our `scantag spectrum` eigenvalues (λ₁..λ₄₀, Voronoi mass)
must equal those of libigl's `cotmatrix` / `massmatrix(VORONOI)` solved by
scipy's shift-invert `eigsh` to 1e-6 relative. Meshes from `--digits DIR`
(OBJ files) are checked too when given.

    python3 tests/spectrum/libigl_check.py [--bin target/debug/scantag] [--digits DIR]
"""
import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

try:
    import igl
    import scipy.sparse.linalg as sla
except ImportError as e:
    print(f"FAIL: libigl/scipy not importable ({e}); pip install libigl scipy", file=sys.stderr)
    sys.exit(1)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
N = 40
REL_TOL = 1e-6


def read_obj(path):
    v, f = [], []
    for line in open(path):
        if line.startswith("v "):
            v.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            f.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    # The same f32 coordinates scantag computes with.
    return np.array(v, dtype=np.float32).astype(np.float64), np.array(f, dtype=np.int64)


def igl_spectrum(v, f, n):
    L = -igl.cotmatrix(v, f)
    M = igl.massmatrix(v, f, igl.MASSMATRIX_TYPE_VORONOI)
    area = M.diagonal().sum()
    sigma = -0.1 * 4 * np.pi / area
    vals = sla.eigsh(L, k=n + 1, M=M, sigma=sigma, which="LM", tol=1e-12)[0]
    return np.sort(vals)[1:]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "debug", "scantag"))
    ap.add_argument("--digits", default=None)
    args = ap.parse_args()
    failures, checks = [], 0
    with tempfile.TemporaryDirectory() as tmp:
        meshes = []
        for i, (phen, seed) in enumerate([
            ("0.5,0.8,0.5,0.5,0.5,0.5", None),
            ("0.5,0.8,0.5,0.5,0.5,0.5", 3),
            ("0.0,0.7,1.0,0.2,0.9,0.1", 7),
            ("1.0,0.3,0.1,0.9,0.2,0.9", 11),
        ]):
            p = os.path.join(tmp, f"body{i}.obj")
            cmd = [args.bin, "body", p, "--phenotype", phen]
            if seed is not None:
                cmd += ["--pose-seed", str(seed)]
            subprocess.run(cmd, check=True, capture_output=True)
            meshes.append((f"body{i} β={phen} pose={seed}", p))
        if args.digits:
            found = sorted(glob.glob(os.path.join(args.digits, "*.obj")))[:4]
            if not found:
                print(f"FAIL: --digits {args.digits} holds no .obj meshes", file=sys.stderr)
                sys.exit(1)
            for p in found:
                meshes.append((os.path.basename(p), p))
        for name, p in meshes:
            r = subprocess.run([args.bin, "spectrum", p, "--n", str(N)], check=True, capture_output=True, text=True)
            ours = np.array(json.loads(r.stdout)["raw"])
            v, f = read_obj(p)
            theirs = igl_spectrum(v, f, N)
            rel = float(np.max(np.abs(ours - theirs) / np.abs(theirs)))
            ok = rel <= REL_TOL
            checks += 1
            print(f"{name}: {len(v)} vertices, max relative difference {rel:.2e} {'ok' if ok else 'FAIL'}")
            if not ok:
                failures.append(name)
    print(f"libigl spectra: {checks - len(failures)} passed, {len(failures)} failed")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
