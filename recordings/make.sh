#!/usr/bin/env bash
# Regenerates the shipped recordings with firmware-sim (deterministic: fixed
# seeds, device clock). Run from the repository root:  bash recordings/make.sh
set -euo pipefail
cargo build -q --release -p firmware-sim -p scantag
sim=target/release/firmware-sim
scantag=target/release/scantag
record() { # name frames sim-args...
  local name=$1 frames=$2; shift 2
  local log; log=$(mktemp)
  "$sim" --frames "$((frames + 30))" "$@" >"$log" &
  local pid=$!
  for _ in $(seq 50); do grep -q '^PORT ' "$log" && break; sleep 0.1; done
  local port; port=$(sed -n 's/^PORT //p' "$log")
  "$scantag" record --source "serial://$port?id=front" --out "recordings/$name.mcap" --frames "$frames" >/dev/null
  kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; rm -f "$log"
  echo "recordings/$name.mcap: $(stat -c %s "recordings/$name.mcap") bytes"
}
# Three simulated people (60 frames each, 3 poses of 20 frames), 320×240 @ 30 fps.
record front-3people 180 --seed 7 --people 3 --hold 20
# One person at 640×400, 40 frames, for the larger-frame path.
record front-640x400 40 --seed 8 --people 1 --hold 20 --width 640 --height 400
# Enrolment: the same three people (seed 7) in three other poses each (pose
# seed 70), 5 frames per pose; and the gallery pipelines/replay.toml queries,
# encoded through that pipeline's own preprocessing.
record enrol-3people 45 --seed 7 --pose-seed 70 --people 3 --hold 5
"$scantag" gallery build --model models/small-bodies --from recordings/enrol-3people.mcap \
  --pipeline pipelines/replay.toml --out recordings/3people-enrolled.gallery
echo "recordings/3people-enrolled.gallery: $(stat -c %s recordings/3people-enrolled.gallery) bytes"
