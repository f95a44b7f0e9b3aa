#!/usr/bin/env bash
# Regenerates the shipped recordings with firmware-sim (deterministic: fixed
# seeds, device clock). Run from the repository root:  bash recordings/make.sh
# (`bash recordings/make.sh ten` makes only the ten-people eval set;
# `bash recordings/make.sh val DIR [SEED]` makes a validation set of ten
# other people into DIR, not shipped: what settings are chosen on, so that
# ten-* is only ever reported; SEED (default 2001) makes another such set;
# `bash recordings/make.sh galleries` rebuilds only the two shipped
# galleries from the shipped recordings, e.g. after a pipeline's model changed.)
set -euo pipefail
cargo build -q --release -p firmware-sim -p scantag
sim=target/release/firmware-sim
scantag=target/release/scantag
record() { # name frames [--extrinsic E] sim-args...
  local name=$1 frames=$2; shift 2
  local ext=()
  if [ "${1:-}" = --extrinsic ]; then ext=(--extrinsic "$2"); shift 2; fi
  local log; log=$(mktemp)
  "$sim" --frames "$((frames + 30))" "$@" >"$log" &
  local pid=$!
  for _ in $(seq 50); do grep -q '^PORT ' "$log" && break; sleep 0.1; done
  local port; port=$(sed -n 's/^PORT //p' "$log")
  "$scantag" record --source "serial://$port?id=${id:-front}" "${ext[@]}" --out "$dir/$name.mcap" --frames "$frames" >/dev/null
  kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; rm -f "$log"
  echo "$dir/$name.mcap: $(stat -c %s "$dir/$name.mcap") bytes"
}
# World ← sensor of a sensor at firmware-sim's default eye (0, −2.6, 0.1)
# looking at the origin: the booth's front sensor. The single-sensor
# recordings declare it, and replay applies it (pipelines/replay.toml repeats
# no matrix).
front=$(grep -A2 'id=front"' pipelines/booth-3-sensors.toml | sed -n 's/^extrinsic = \[\(.*\)\]/\1/p' | tr -d ' ')
dir=recordings
if [ "${1:-all}" = val ]; then dir=${2:?usage: make.sh val DIR}; mkdir -p "$dir"; fi
if [ "${1:-all}" = all ]; then
# Three simulated people (60 frames each, 3 poses of 20 frames), 320×240 @ 30 fps.
record front-3people 180 --extrinsic "$front" --seed 7 --people 3 --hold 20
# One person at 640×400, 40 frames, for the larger-frame path.
record front-640x400 40 --extrinsic "$front" --seed 8 --people 1 --hold 20 --width 640 --height 400
# Enrolment: the same three people (seed 7) in three other poses each (pose
# seed 70), 5 frames per pose; and the gallery pipelines/replay.toml queries,
# encoded through that pipeline's own preprocessing.
record enrol-3people 45 --extrinsic "$front" --seed 7 --pose-seed 70 --people 3 --hold 5
fi
# The galleries the single-sensor pipelines query, encoded by their own
# models (X and z_I of small-views-sw30, z_E of the pose model small-bodies:
# `[model] pose_path`) and preprocessing.
gallery() { # recording pipeline out
  "$scantag" gallery build --model models/small-views-sw30 --pose-model models/small-bodies \
    --from "$1" --pipeline "$2" --out "$3"
  echo "$3: $(stat -c %s "$3") bytes"
}
if [ "${1:-all}" = all ] || [ "${1:-all}" = galleries ]; then
  gallery recordings/enrol-3people.mcap pipelines/replay.toml recordings/3people-enrolled.gallery
fi
if [ "${1:-all}" = galleries ]; then
  gallery recordings/ten-enrol-front.mcap pipelines/replay-ten.toml recordings/ten-enrolled.gallery
  exit 0
fi
# Held-out people for `scantag eval live` (#13): ten people (seed 1001) no
# training run draws, seen by the three sensors of
# pipelines/booth-3-sensors.toml, hardware-synchronised (--sync: frame k is
# stamped k/30 s on every sensor, so the three recordings fuse on device
# time). Enrolment: three poses each (pose seed 1002), 2 frames per pose;
# queries: three other poses (pose seed 1003). The front sensor alone is the
# single-sensor case (pipelines/replay.toml).
booth() { # set pose-seed [people-seed]
  local set=$1 pose_seed=$2 people_seed=${3:-1001} i=0
  for eye in "0,-2.6,0.1" "2.2,1.4,0.3" "-2.2,1.4,-0.2"; do
    local sensor; sensor=$(echo front back-left back-right | cut -d' ' -f$((i + 1)))
    local e; e=$(grep -A2 "id=$sensor\"" pipelines/booth-3-sensors.toml | sed -n 's/^extrinsic = \[\(.*\)\]/\1/p' | tr -d ' ')
    id=$sensor record "ten-$set-$sensor" 60 --extrinsic "$e" --sync --seed "$people_seed" --pose-seed "$pose_seed" \
      --people 10 --hold 2 --eye "$eye"
    i=$((i + 1))
  done
}
if [ "${1:-all}" = val ]; then
  # Validation: ten other people (seed 2001, or make.sh val DIR SEED: people
  # SEED, enrolment poses SEED+1, queries SEED+2), same layout and counts.
  vs=${3:-2001}
  booth enrol $((vs + 1)) "$vs"
  booth query $((vs + 2)) "$vs"
  exit 0
fi
booth enrol 1002
booth query 1003
# README command 1's gallery: the ten enrolled through pipelines/replay-ten.toml.
gallery recordings/ten-enrol-front.mcap pipelines/replay-ten.toml recordings/ten-enrolled.gallery
