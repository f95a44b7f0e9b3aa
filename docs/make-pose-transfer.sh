#!/usr/bin/env bash
# Regenerates docs/pose-transfer.png with the shipped model: two pairs of
# Anny bodies (pose source A, shape source B), each row A | B | transfer.
# Run from the repository root:  bash docs/make-pose-transfer.sh
set -euo pipefail
scantag=${SCANTAG:-target/release/scantag}
t=$(mktemp -d)
"$scantag" body "$t/a1.obj" --phenotype 0.2,0.5,0.5,0.4,0.5,0.5 --pose-seed 11 --amplitude 0.8 >/dev/null
"$scantag" body "$t/b1.obj" --phenotype 0.9,0.9,0.8,0.9,0.9,0.5 --pose-seed 12 --amplitude 0.3 >/dev/null
"$scantag" body "$t/a2.obj" --phenotype 0.8,0.7,0.6,0.5,0.6,0.5 --pose-seed 13 --amplitude 0.8 >/dev/null
"$scantag" body "$t/b2.obj" --phenotype 0.1,0.4,0.3,0.2,0.2,0.5 --pose-seed 14 --amplitude 0.3 >/dev/null
"$scantag" transfer --model models/small-bodies --sample-surface 4096 \
  --pose "$t/a1.obj" --shape "$t/b1.obj" --pose "$t/a2.obj" --shape "$t/b2.obj" \
  --out "$t/r.ply" --png docs/pose-transfer.png
rm -rf "$t"
echo docs/pose-transfer.png
