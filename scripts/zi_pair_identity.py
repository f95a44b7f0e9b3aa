#!/usr/bin/env python3
"""Identity by the nearest person mean on two models' z_I side by side.

README "Person matching whitened within people", rules 22-23 of
docs/rule-log.md: would a second encoder per frame name more people?
Inputs are `scantag eval live --frames-out F` files of two models on the
same recordings; frames are matched by (sensor, seq), enrolled against
queried by the file's `set`. Prints each model's own person-mean top-1
(which must equal eval's `identity_mean_top1` of z_i) and the pair's.

  python3 scripts/zi_pair_identity.py A.jsonl B.jsonl [--scaled]

--scaled divides each dimension by its spread over the enrolled frames
(after centring) before concatenating; without it the codes are
concatenated as they are.
"""
import argparse
import json
import math


def load(path):
    sets = {"enrol": {}, "query": {}}
    with open(path) as f:
        for line in f:
            r = json.loads(line)
            sets[r["set"]][(r["sensor"], r["seq"])] = (r["label"], r["z_i"])
    return sets


def scaled(sets):
    rows = [v for _, v in sets["enrol"].values()]
    d, n = len(rows[0]), len(rows)
    mu = [sum(r[i] for r in rows) / n for i in range(d)]
    sd = [math.sqrt(sum((r[i] - mu[i]) ** 2 for r in rows) / n) or 1.0 for i in range(d)]
    return {
        s: {k: (l, [(v[i] - mu[i]) / sd[i] for i in range(d)]) for k, (l, v) in frames.items()}
        for s, frames in sets.items()
    }


def person_top1(sets):
    sums = {}
    for label, v in sets["enrol"].values():
        c, acc = sums.setdefault(label, [0, [0.0] * len(v)])
        sums[label] = [c + 1, [a + b for a, b in zip(acc, v)]]
    means = {l: [x / c for x in acc] for l, (c, acc) in sums.items()}
    hits = 0
    for label, v in sets["query"].values():
        best = min(means, key=lambda p: sum((a - b) ** 2 for a, b in zip(means[p], v)))
        hits += best == label
    return hits / len(sets["query"])


def joined(a, b):
    out = {}
    for s in ("enrol", "query"):
        if a[s].keys() != b[s].keys():
            raise SystemExit(f"the two files hold different {s} frames")
        out[s] = {k: (a[s][k][0], a[s][k][1] + b[s][k][1]) for k in a[s]}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--scaled", action="store_true")
    x = ap.parse_args()
    a, b = load(x.a), load(x.b)
    print(json.dumps({
        "a": person_top1(a),
        "b": person_top1(b),
        "pair": person_top1(joined(scaled(a), scaled(b)) if x.scaled else joined(a, b)),
    }))


if __name__ == "__main__":
    main()
