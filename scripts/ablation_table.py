#!/usr/bin/env python3
"""The paper's §5.4 ablation table (its Table of "disentanglement penalty
ablations") for our bodies GDVAE: for each condition — REG (all penalties),
NJ (`--no-jacobian`), NC (`--no-covariance`), NJC (neither) — the pose-aware
retrieval errors E_β and E_θ of X, z, z_E and z_I on the test split
(`scantag eval retrieval --json`, run here on every model), and the
entanglement terms the paper plots (held-out l_v, and the training
minibatch's inter-group covariance, Jacobian and TC at the exported epoch,
from each model's model.json). Several models per condition (seeds): mean
± SEM across them, each model's figure a mean over its `--repeats`
encodings.

    python3 scripts/ablation_table.py --bin target/release/scantag --data D \\
        REG=runs/full,runs/full-s1 NJ=runs/nojac NC=runs/nocov NJC=runs/neither
"""
import argparse
import json
import math
import subprocess

PAPER_SMPL = {  # Table (ablations), SMPL rows: E_β / E_θ of X, z, z_E, z_I
    "REG": ((0.856, 0.922, 0.997, 0.928), (0.577, 0.726, 0.709, 0.947)),
    "NJ": ((0.858, 0.907, 1.006, 0.895), (0.578, 0.695, 0.812, 0.908)),
    "NC": ((0.855, 0.908, 0.995, 0.905), (0.578, 0.727, 0.836, 0.909)),
    "NJC": ((0.857, 0.888, 0.992, 0.921), (0.578, 0.693, 0.722, 0.965)),
}
SPACES = ["X", "z", "z_E", "z_I"]
TERMS = [("val_l_v", "held-out l_v"), ("covariance", "COV (train)"),
         ("jacobian", "J (train)"), ("tc_inter", "TC between groups (train)")]


def mean_sem(v):
    n = len(v)
    m = sum(v) / n
    if n < 2:
        return m, None
    sd = math.sqrt(sum((x - m) ** 2 for x in v) / (n - 1))
    return m, sd / math.sqrt(n)


def cell(v):
    m, se = mean_sem(v)
    return f"{m:.3f}" if se is None else f"{m:.3f} ± {se:.3f}"


def retrieval(binary, model, data, n, repeats):
    out = subprocess.run([binary, "eval", "retrieval", "--model", model, "--data", data,
                          "--n", str(n), "--repeats", str(repeats), "--json"],
                         check=True, capture_output=True, text=True).stdout
    rows = {r["space"]: r for r in json.loads(out)["rows"]}
    return {s: (rows[s]["e_beta"], rows[s]["e_theta"]) for s in SPACES}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("conditions", nargs="+", help="NAME=MODEL[,MODEL...]")
    a = ap.parse_args()
    print("| condition (models) | | X | z | z_E | z_I | paper SMPL (X, z, z_E, z_I) |")
    print("|---|---|---|---|---|---|---|")
    terms = []
    for c in a.conditions:
        name, models = c.split("=", 1)
        models = models.split(",")
        got = [retrieval(a.bin, m, a.data, a.n, a.repeats) for m in models]
        paper = PAPER_SMPL.get(name)
        for i, err in enumerate(["E_β", "E_θ"]):
            cells = [cell([g[s][i] for g in got]) for s in SPACES]
            ref = " / ".join(f"{v:.3f}" for v in paper[i]) if paper else ""
            label = f"{name} ({len(models)})" if i == 0 else ""
            print(f"| {label} | {err} | " + " | ".join(cells) + f" | {ref} |")
        metrics = [json.load(open(f"{m}/model.json"))["metrics"]["vae"] for m in models]
        terms.append((name, len(models), [cell([x[k] for x in metrics]) for k, _ in TERMS]))
    print()
    print("| condition (models) | " + " | ".join(t for _, t in TERMS) + " |")
    print("|---|" + "---|" * len(TERMS))
    for name, n, cells in terms:
        print(f"| {name} ({n}) | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
