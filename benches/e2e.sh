#!/usr/bin/env bash
# End-to-end pipeline benchmark (issue #7, BENCHMARKS.md "Pipeline end to end").
#
# 1. Records firmware-sim through a real pty at 320×240 and 640×400, from the
#    three booth eyes at once (`scantag record`, 30 fps, device clock).
# 2. Replays them through `scantag run` in LIVE mode, paced at the recorded
#    30 fps (`?realtime=1`: the simulator's ray casting is not on the host's
#    bill, as a real sensor's work is not), one sensor and the 3-sensor booth,
#    N = 1024, models/small-bodies unless E2E_MODEL names another, shape + pose
#    lookups, JSON lines to a file.
# 3. Replays each unpaced in REPLAY mode (lossless, as fast as it goes) for
#    the throughput ceiling.
# Prints one JSON summary per run and a Markdown table.
#
#   bash benches/e2e.sh [FRAMES]     (default 600 frames = 20 s per paced run)
#   E2E_WORK=DIR keeps (and reuses) the recordings; E2E_ONLY="640x400:1" runs one row pair;
#   E2E_VOXEL=0.02 sets the voxel edge (default 0.01 m, as the shipped pipelines);
#   E2E_QUEUE=2 the channel depth (default 4); E2E_SCANTAG=BIN, E2E_SIM=BIN other builds;
#   E2E_MODEL=DIR the model (default models/small-bodies), E2E_SUBSETS=K its
#   averaged subsets (default 1), E2E_POSE_MODEL=DIR a pose model (default none).
set -euo pipefail
cd "$(dirname "$0")/.."
frames=${1:-600}
# E2E_SCANTAG / E2E_SIM run other builds (a before/after pair in one session).
if [ -z "${E2E_SCANTAG:-}" ]; then
  cargo build -q --release --no-default-features -p scantag -p firmware-sim
fi
sim=${E2E_SIM:-target/release/firmware-sim}
scantag=${E2E_SCANTAG:-target/release/scantag}
if [ -n "${E2E_WORK:-}" ]; then
  work=$E2E_WORK; mkdir -p "$work"
else
  work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
fi
eyes=("0,-2.6,0.1" "2.2,1.4,0.3" "-2.2,1.4,-0.2")
# World ← sensor for each eye (as pipelines/booth-3-sensors.toml).
ext=(
  "[1.0, 0.0, 0.0, 0.0, -0.0, -0.038433, 0.999261, -2.6, 0.0, -0.999261, -0.038433, 0.1, 0.0, 0.0, 0.0, 1.0]"
  "[-0.536875, 0.096423, -0.838133, 2.2, 0.843661, 0.061360, -0.533358, 1.4, 0.0, -0.993447, -0.114291, 0.3, 0.0, 0.0, 0.0, 1.0]"
  "[-0.536875, 0.064516, 0.841191, -2.2, -0.843661, -0.041056, -0.535303, 1.4, 0.0, -0.997072, 0.076472, -0.2, 0.0, 0.0, 0.0, 1.0]"
)
record() { # size eye-index
  local size=$1 i=$2 w=${1%x*} h=${1#*x} log
  [ -s "$work/$size-s$i.mcap" ] && return 0
  log=$(mktemp)
  "$sim" --seed 7 --people 3 --hold 20 --fps 30 --width "$w" --height "$h" \
    --eye "${eyes[$i]}" --frames "$((frames + 60))" >"$log" &
  local pid=$!
  for _ in $(seq 100); do grep -q '^PORT ' "$log" && break; sleep 0.1; done
  "$scantag" record --source "serial://$(sed -n 's/^PORT //p' "$log")?id=s$i" \
    --out "$work/$size-s$i.mcap" --frames "$frames" >/dev/null 2>&1
  kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; rm -f "$log"
}
pipeline() { # file mode size sensors realtime
  local f=$1 mode=$2 size=$3 n=$4 rt=$5
  {
    printf '[pipeline]\nmode = "%s"\nqueue = %s\n' "$mode" "${E2E_QUEUE:-4}"
    for i in $(seq 0 $((n - 1))); do
      printf '[[source]]\nurl = "%s/%s-s%d.mcap%s"\nextrinsic = %s\n' "$work" "$size" "$i" "$rt" "${ext[$i]}"
    done
    [ "$n" -gt 1 ] && printf '[fusion]\ntolerance_ms = 40\ntime_base = "arrival"\n'
    printf '[preprocess]\ncrop = { min = [-1.0, -1.0, -1.2], max = [1.0, 1.0, 1.2] }\nvoxel = %s\n' "${E2E_VOXEL:-0.01}"
    printf 'outliers = { neighbors = 20, std_ratio = 2.0 }\n'
    printf '[model]\npath = "%s"\nsubsets = %s\n' "$model" "${E2E_SUBSETS:-1}"
    [ -n "${E2E_POSE_MODEL:-}" ] && printf 'pose_path = "%s"\n' "$E2E_POSE_MODEL"
    printf '[gallery]\npath = "%s"\nspaces = ["shape", "pose"]\nk = 3\n' "$gallery"
    printf '[[sink]]\nkind = "jsonl"\npath = "%s/tags.jsonl"\n' "$work"
  } >"$f"
}
# The shipped gallery records its encoder (small-views-sw30, z_E from
# small-bodies) and `run` refuses it to any other: another model or pose
# model gets the same 45 frames enrolled by itself (the model's own input
# steps; the lookups cost the same).
model=${E2E_MODEL:-models/small-bodies}
if [ "$model" = models/small-views-sw30 ] && [ "${E2E_POSE_MODEL:-}" = models/small-bodies ]; then
  gallery=recordings/3people-enrolled.gallery
else
  gallery=$work/enrolled.gallery
  "$scantag" gallery build --model "$model" ${E2E_POSE_MODEL:+--pose-model "$E2E_POSE_MODEL"} \
    --from recordings/enrol-3people.mcap --out "$gallery" >/dev/null
fi
for size in 320x240 640x400; do
  for i in 0 1 2; do record "$size" "$i" & done
  wait
done
echo "| depth | sensors | mode | tags/frames | frames/s | latency p50 | p99 | preprocess p50/p99 | encode p50/p99 | drops |"
echo "|---|---|---|---|---|---|---|---|---|---|"
for size in 320x240 640x400; do
  for n in 1 3; do
    if [ -n "${E2E_ONLY:-}" ] && [ "$E2E_ONLY" != "$size:$n" ]; then continue; fi
    for mode in live replay; do
      rt=""; [ "$mode" = live ] && rt="?realtime=1"
      pipeline "$work/p.toml" "$mode" "$size" "$n" "$rt"
      "$scantag" run "$work/p.toml" 2>"$work/err" >/dev/null
      s=$(sed -n 's/^summary: //p' "$work/err")
      echo "$s" >&2
      python3 - "$size" "$n" "$mode" "$s" <<'EOF'
import json, sys
size, n, mode, s = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
st = s["stages"]
print(f"| {size} | {n} | {mode} | {s['tags']}/{s['frames_in']} | {s['fps']:.1f} | "
      f"{s['latency_p50_ms']:.1f} ms | {s['latency_p99_ms']:.1f} ms | "
      f"{st['preprocess']['p50_ms']:.1f}/{st['preprocess']['p99_ms']:.1f} ms | "
      f"{st['encode']['p50_ms']:.1f}/{st['encode']['p99_ms']:.1f} ms | {sum(s['dropped'].values())} |")
EOF
    done
  done
done
