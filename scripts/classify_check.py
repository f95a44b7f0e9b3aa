#!/usr/bin/env python3
"""A second implementation of Table 1's classifiers (`scantag eval classify`).

Reads the codes `scantag eval classify --codes FILE` wrote and fits, per
latent segment, scikit-learn's LinearSVC (the paper's classifier) and
LogisticRegression (the same model as scantag's, λ matched) on standardised
training codes; prints test accuracy. With `--knn`, a 5-nearest-neighbour
classifier too (not linear: how much identity the segment holds at all).

    pip install scikit-learn numpy
    python3 scripts/classify_check.py CODES.jsonl [--knn] [--scantag TABLE.json]

With `--scantag` (the `--json` output of the same `eval classify` run), it
exits 1 unless scantag's accuracy equals LogisticRegression's within
`--tol` on every segment: both minimise the same convex objective.
"""
import sys
import argparse
import json

import numpy as np
from sklearn.linear_model import LogisticRegression
from sklearn.neighbors import KNeighborsClassifier
from sklearn.preprocessing import StandardScaler
from sklearn.svm import LinearSVC

SEGMENTS = {
    "z_R": ["z_r"], "z_E": ["z_e"], "z_I": ["z_i"], "z_RE": ["z_r", "z_e"],
    "z_RI": ["z_r", "z_i"], "z_EI": ["z_e", "z_i"], "z": ["z_r", "z_e", "z_i"],
    "X": ["x"], "S": ["r", "x"],
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("codes")
    ap.add_argument("--knn", action="store_true")
    ap.add_argument("--scantag", help="scantag's `eval classify --json` output")
    ap.add_argument("--tol", type=float, default=0.015)
    a = ap.parse_args()
    rows = [json.loads(l) for l in open(a.codes)]
    # The scored digits are "test" (the test split) or "validation".
    split = {"train": [r for r in rows if r["split"] == "train"],
             "test": [r for r in rows if r["split"] != "train"]}
    y = {s: np.array([r["digit"] for r in split[s]]) for s in split}
    n = len(split["train"])
    ours = {}
    if a.scantag:
        ours = dict(json.load(open(a.scantag))["rows"])
    cols = ["svm", "logreg"] + (["knn5"] if a.knn else []) + (["scantag"] if ours else [])
    bad = []
    print("| segment | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for name, keys in SEGMENTS.items():
        x = {s: np.array([sum((r[k] for k in keys), []) for r in split[s]]) for s in split}
        sc = StandardScaler().fit(x["train"])
        tr, te = sc.transform(x["train"]), sc.transform(x["test"])
        models = [
            LinearSVC(C=1.0, max_iter=20000),
            # scantag: mean CE + (1e-3 / 2)·‖W‖²  ⇔  C = 1 / (1e-3 · n)
            LogisticRegression(C=1.0 / (1e-3 * n), max_iter=5000),
        ]
        if a.knn:
            models.append(KNeighborsClassifier(5))
        acc = [m.fit(tr, y["train"]).score(te, y["test"]) for m in models]
        if name in ours:
            acc.append(ours[name])
            if abs(ours[name] - acc[1]) > a.tol:
                bad.append(f"{name}: scantag {ours[name]:.4f} vs LogisticRegression {acc[1]:.4f}")
        elif ours:
            acc.append(float("nan"))
        print(f"| {name} | " + " | ".join(f"{v:.3f}" for v in acc) + " |")
    if ours and not bad:
        print(f"scantag's classifier agrees with scikit-learn's within {a.tol}")
    for b in bad:
        print("MISMATCH " + b, file=sys.stderr)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
