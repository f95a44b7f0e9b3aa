#!/usr/bin/env python3
"""The exported encoder is standard ONNX (issue #4/#6): `onnx.checker`
accepts it, and onnxruntime running it on the same input gives the codes
`scantag encode --json` prints (tract) to 1e-4.

    python3 tests/model/onnx_check.py [--bin target/debug/scantag]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

try:
    import onnx
    import onnxruntime as ort
except ImportError as e:
    print(f"FAIL: pip install onnx onnxruntime ({e})", file=sys.stderr)
    sys.exit(1)


def write_ply(path, pts):
    pts = np.ascontiguousarray(pts, dtype="<f4")
    with open(path, "wb") as f:
        f.write(b"ply\nformat binary_little_endian 1.0\nelement vertex %d\n"
                b"property float x\nproperty float y\nproperty float z\nend_header\n" % len(pts))
        f.write(pts.tobytes())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="target/debug/scantag")
    args = ap.parse_args()
    failures, checks = [], 0
    with tempfile.TemporaryDirectory() as tmp:
      init = os.path.join(tmp, "m")
      subprocess.run([args.bin, "model", "init", "--out", init, "--points", "512", "--seed", "4"], check=True, capture_output=True)
      # The random-weight folder and the committed trained model.
      for model in [init, "models/small-bodies"]:
        card = json.load(open(os.path.join(model, "model.json")))
        npts = card["input_points"]
        for f in ["encoder.onnx", "decoder.onnx"]:
            onnx.checker.check_model(onnx.load(os.path.join(model, f)), full_check=True)
            checks += 1
            print(f"onnx.checker: {model}/{f} ok")
        dec = ort.InferenceSession(os.path.join(model, "decoder.onnx"), providers=["CPUExecutionProvider"])
        a = card["arch"]
        z = {"z_r": np.zeros((2, a["z_r"]), np.float32), "z_e": np.ones((2, a["z_e"]), np.float32), "z_i": np.zeros((2, a["z_i"]), np.float32)}
        out = dict(zip([o.name for o in dec.get_outputs()], dec.run(None, z)))
        shape_ok = out["points"].shape == (2, a["out_points"], 3) and out["X_hat"].shape == (2, a["latent"])
        qn = np.linalg.norm(out["R_hat"], axis=1)
        checks += 1
        if not (shape_ok and np.allclose(qn, 1.0, atol=1e-5)):
            failures.append(f"{model} decoder outputs")
        print(f"onnxruntime decoder: points {out['points'].shape}, |R_hat| = {qn.round(6)} {'ok' if shape_ok else 'FAIL'}")
        sess = ort.InferenceSession(os.path.join(model, "encoder.onnx"), providers=["CPUExecutionProvider"])
        rng = np.random.default_rng(3)
        for trial in range(3):
            pts = (rng.standard_normal((npts, 3)) * [0.3, 0.8, 0.2] + [1.0, 2.0, -0.5]).astype(np.float32)
            src = os.path.join(tmp, f"c{trial}.ply")
            write_ply(src, pts)
            out = json.loads(subprocess.run([args.bin, "encode", src, "--model", model, "--json"], check=True, capture_output=True, text=True).stdout)
            # The model's preprocessing (f64 as scantag): all its input
            # points, centred on the centroid, then scaled into the unit
            # sphere — or, for "centroid-metric" (#12), left in metres.
            p = pts.astype(np.float64)
            c = p.mean(axis=0)
            norm = card.get("normalization", "centroid")
            if norm == "centroid":
                r = np.sqrt(((p - c) ** 2).sum(axis=1).max())
            elif norm == "centroid-metric":
                r = 1.0
            else:
                sys.exit(f"{model}: normalization {norm!r} has no reference here")
            x = ((p - c) / r).astype(np.float32)[None]
            res = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {"points": x})))
            codes = out["codes"]
            pairs = [("R", "r"), ("X", "x"), ("mu_r", "z_r"), ("mu_e", "z_e"), ("mu_i", "z_i"), ("logvar_i", "logvar_i")]
            worst = max(float(np.max(np.abs(res[a][0] - np.array(codes[b])) / np.maximum(1.0, np.abs(res[a][0])))) for a, b in pairs)
            checks += 1
            ok = worst <= 1e-4
            print(f"cloud {trial}: onnxruntime vs tract max relative difference {worst:.2e} {'ok' if ok else 'FAIL'}")
            if not ok:
                failures.append(trial)
    print(f"onnx checks: {checks - len(failures)} passed, {len(failures)} failed")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
