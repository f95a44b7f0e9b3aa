#!/usr/bin/env python3
"""Across-model mean ± SEM of `scantag eval retrieval` and `scantag eval
transfer` Markdown outputs, one file of each per seeded model (README,
"Bodies"): python3 scripts/seed_table.py --retrieval r0.txt r1.txt r2.txt
--transfer t0.txt t1.txt t2.txt"""
import argparse
import math
import re


def mean_sem(v):
    n = len(v)
    m = sum(v) / n
    sd = math.sqrt(sum((x - m) ** 2 for x in v) / (n - 1)) if n > 1 else float("nan")
    return m, sd / math.sqrt(n)


def first_number(cell):
    return float(cell.split("±")[0].split("%")[0])


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--retrieval", nargs="+", required=True)
    ap.add_argument("--transfer", nargs="+", required=True)
    a = ap.parse_args()
    rows = {}
    for f in a.retrieval:
        for line in open(f):
            m = re.match(r"\| (E_β|E_θ|E_β height|E_β weight) \| (.*) \|$", line.strip())
            if m:
                rows.setdefault(m.group(1), []).append([first_number(c) for c in m.group(2).split("|")])
    paper = {"E_β": "0.928 (z_I) / 0.997 (z_E)", "E_θ": "0.947 (z_I) / 0.709 (z_E), X 0.577"}
    print("| 3 seeds | X | z | z_E | z_I | paper, SMPL |\n|---|---|---|---|---|---|")
    for k in ["E_β", "E_θ", "E_β height", "E_β weight"]:
        cells = ["%.3f ± %.3f" % mean_sem(list(c)) for c in zip(*rows[k])]
        print(f"| {k} | " + " | ".join(cells) + f" | {paper.get(k, '')} |")
    keys = {"| the true body": "transfer Chamfer to the truth (m)", "| A, the pose": "… to A, the pose source",
            "| B, the shape": "… to B, the shape source", "| closer": "% of pairs closer to the truth"}
    got = {k: [] for k in keys}
    for f in a.transfer:
        for line in open(f):
            for k in keys:
                if line.startswith(k):
                    got[k].append(first_number(line.split("|")[2]))
    for k, name in keys.items():
        m, se = mean_sem(got[k])
        print(f"| {name} | " + (f"{m:.0f} ± {se:.0f}" if "closer" in k else f"{m:.4f} ± {se:.4f}") + " | | | | |")


if __name__ == "__main__":
    main()
