#!/usr/bin/env bash
# The daemon under load (#16), both figures of its must-show, for one build:
#
#   1. one client adds ADDS entries by codes into an empty gallery, each
#      acknowledged (durable) before the next: adds/s;
#   2. a daemon holding N entries (bulk-imported), 4 clients, 1 write per 10
#      requests, SECONDS s: query p50/p99, writes/s, and every acknowledged
#      write fetched afterwards; once per lookup mix of MIXES (default
#      "shape shape,pose pose": identity lookups by z_I, half z_I and half
#      z_E, pose lookups by z_E), each on a fresh copy of the N-entry file.
#
#   bash benches/daemon_load.sh SCANTAG DAEMON_LOAD [N] [SECONDS] [ADDS]
#
# SCANTAG and DAEMON_LOAD are release binaries (`cargo build --release --bin
# scantag --example daemon_load`). FORMAT=v1 writes the big gallery with
# benches/write_v1_gallery.py instead of `scantag gallery import`, for builds
# from before #16 (which read only v1 files and have no import). CLIENT=ureq
# uses the client of the figures before 2026-12-23 (see the example's doc).
# Prints one JSON line per figure. Needs python3 (standard library).
set -euo pipefail
BIN=$(realpath "$1")
LOAD=$(realpath "$2")
N=${3:-1000000}
SECS=${4:-30}
ADDS=${5:-20000}
MODEL=${MODEL:-models/small-bodies}
WORK=$(mktemp -d /tmp/daemon-load.XXXXXX)
trap 'if [ -n "${PID:-}" ]; then kill "$PID" 2>/dev/null || true; fi; rm -rf "$WORK"' EXIT
DIMS=$(python3 -c "import json,sys; a=json.load(open(sys.argv[1]))['arch']; print(f\"{a['latent']},{a['z_r']},{a['z_e']},{a['z_i']}\")" "$MODEL/model.json")

serve() { # gallery file → sets PID and URL
  "$BIN" serve --model "$MODEL" --gallery "$1" --listen 127.0.0.1:0 >"$WORK/serve.out" 2>"$WORK/serve.err" &
  PID=$!
  for _ in $(seq 1 600); do
    if grep -q '^LISTEN ' "$WORK/serve.out" 2>/dev/null; then break; fi
    sleep 0.5
  done
  URL="http://$(awk '/^LISTEN /{print $2}' "$WORK/serve.out")"
}
stop() {
  kill -TERM "$PID"
  wait "$PID" || true
  PID=
}

# 1. Adds into an empty gallery.
serve "$WORK/adds.gallery"
"$LOAD" adds "$URL" "$ADDS"
stop

# 2. Mixed load on N entries.
"$LOAD" gen "$N" "$DIMS" 1 >"$WORK/entries.jsonl"
t0=$(date +%s.%N)
if [ "${FORMAT:-v2}" = v1 ]; then
  python3 "$(dirname "$0")/write_v1_gallery.py" "$WORK/entries.jsonl" "$DIMS" "$WORK/big.gallery" >/dev/null
else
  "$BIN" gallery import "$WORK/entries.jsonl" --out "$WORK/big.gallery" --model "$MODEL" >/dev/null
fi
t_import=$(date +%s.%N)
for MIX in ${MIXES:-shape shape,pose pose}; do
  cp "$WORK/big.gallery" "$WORK/run.gallery"
  t1=$(date +%s.%N)
  serve "$WORK/run.gallery"
  t2=$(date +%s.%N)
  python3 -c "import json,sys; print(json.dumps({'mode':'setup','entries':int(sys.argv[1]),'import_s':float(sys.argv[3])-float(sys.argv[2]),'daemon_start_s':float(sys.argv[5])-float(sys.argv[4]),'file_bytes':int(sys.argv[6])}))" \
    "$N" "$t0" "$t_import" "$t1" "$t2" "$(stat -c %s "$WORK/big.gallery")"
  LOOKUP_SPACES=$MIX "$LOAD" mixed "$URL" 4 "$SECS" 10 "${CLIENT:-raw}"
  echo "{\"mode\":\"rss\",\"lookups\":\"$MIX\",\"daemon_peak_rss_kb\":$(awk '/VmHWM/{print $2}' "/proc/$PID/status")}"
  stop
  rm -f "$WORK/run.gallery" "$WORK/run.gallery.wal"
done
