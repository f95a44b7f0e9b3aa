#!/usr/bin/env bash
# The pipeline on one core (issue #16 item 5, BENCHMARKS.md "Pipeline on one
# core"): `recordings/front-640x400.mcap` (40 frames, 640×400, one person)
# replayed through the shipped chain — its recorded extrinsic, crop, 1 cm
# voxels, outliers (k 20, 2σ), the model's resampling to N and encoding
# with the shipped model (the `small` architecture, as models/small-bodies
# was until session 14) on ONE subset per frame — the file's `subsets = 8`
# is set to 1 here, so the figures stay comparable with the earlier rows and
# measure what a sensor costs, not the averaging (8 subsets: BENCHMARKS
# "The cost of averaged subsets") —, shape + pose lookups in the shipped gallery, JSON
# lines to a file — with every thread of the process pinned to one core
# (`taskset -c CORE`). Lossless replay mode, unpaced: frames/s is what one
# core sustains. Each run's summary gives each stage's thread CPU per frame
# (Linux /proc/thread-self/schedstat); the script prints the median over
# RUNS runs and a Markdown row. A run's wall time includes loading the model
# and the gallery, so each run is paired with one that stops after the first
# tag (`--frames 1`): steady frames/s = 39 / (median T₄₀ − median T₁).
#
#   bash benches/one_core.sh [RUNS] [CORE]     (defaults: 7 runs, core 0)
#   ONE_CORE_BIN=path/to/scantag uses that binary instead of building one.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-7}
core=${2:-0}
if [ -z "${ONE_CORE_BIN:-}" ]; then
  cargo build -q --release --no-default-features --bin scantag
  bin=target/release/scantag
else
  bin=$ONE_CORE_BIN
fi
work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
sed -e 's#^url = "recordings/front-3people.mcap"#url = "recordings/front-640x400.mcap"#' \
    -e "s#^path = \"-\"#path = \"$work/tags.jsonl\"#" \
    -e 's#^subsets = [0-9]*#subsets = 1#' pipelines/replay.toml > "$work/p.toml"
grep -q front-640x400 "$work/p.toml"
grep -q '^subsets = 1' "$work/p.toml"
for i in $(seq "$runs"); do
  rm -f "$work/tags.jsonl"
  taskset -c "$core" "$bin" run "$work/p.toml" 2>&1 >/dev/null | sed -n 's/^summary: //p' > "$work/s$i.json"
  taskset -c "$core" "$bin" run "$work/p.toml" --frames 1 2>&1 >/dev/null | sed -n 's/^summary: //p' > "$work/f$i.json"
done
python3 - "$work" "$runs" "$core" "$bin" <<'PY'
import json, statistics as st, sys
work, runs, core, binary = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
ss = [json.load(open(f"{work}/s{i}.json")) for i in range(1, runs + 1)]
for s in ss:
    assert s["tags"] == s["frames_in"] == 40, s
ff = [json.load(open(f"{work}/f{i}.json")) for i in range(1, runs + 1)]
fps = [s["fps"] for s in ss]
t40, t1 = st.median(s["seconds"] for s in ss), st.median(f["seconds"] for f in ff)
steady = (40 - 1) / (t40 - t1)
c40, c1 = st.median(s["process_cpu_s"] for s in ss), st.median(f["process_cpu_s"] for f in ff)
process_ms = (c40 - c1) / (40 - 1) * 1e3  # the whole process's CPU per steady frame
stages = ["preprocess", "encode", "retrieve", "sink"]
cpu = {n: st.median(s["stages"][n]["cpu_ms_per_frame"] for s in ss) for n in stages}
print(json.dumps({"runs": runs, "core": core, "binary": binary,
                  "steady_fps": steady, "t40_s": t40, "t1_s": t1,
                  "run_fps_median": st.median(fps), "run_fps_min": min(fps), "run_fps_max": max(fps),
                  "cpu_ms_per_frame_median": cpu, "process_cpu_ms_per_frame": process_ms,
                  "peak_rss_kib_median": st.median(s["peak_rss_kib"] or 0 for s in ss)}, indent=1))
print("| steady frames/s | whole run frames/s (median, min–max) | " + " | ".join(f"{n} CPU ms/frame" for n in stages) + " | stages' sum | whole process |")
print("|---|---|" + "---|" * (len(stages) + 2))
print(f"| **{steady:.1f}** | {st.median(fps):.1f} ({min(fps):.1f}–{max(fps):.1f}) | "
      + " | ".join(f"{cpu[n]:.2f}" for n in stages) + f" | {sum(cpu.values()):.2f} | {process_ms:.1f} |")
PY
