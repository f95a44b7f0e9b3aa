#!/usr/bin/env bash
# How long a replica of a replicated gallery (#17) takes to start on a
# stream that already holds ADDS enrolments: it rebuilds its gallery from
# the whole stream (no local snapshot) before it listens. One
# `nats-server -js`; replica A takes ADDS adds by codes
# (examples/daemon_load.rs `adds`); then replica B starts, and the time
# from its spawn to its LISTEN line is printed beside the same start on an
# empty stream (the model load and setup, which every start pays).
#
#   cargo build --release --bin scantag --example daemon_load
#   bash benches/nats_replica_start.sh target/release/scantag target/release/examples/daemon_load [ADDS]
#
# Needs nats-server (Debian package) on PATH. Prints one JSON line.
set -euo pipefail
BIN=$(realpath "$1")
LOAD=$(realpath "$2")
ADDS=${3:-100000}
MODEL=${MODEL:-models/small-views-sw30}
WORK=$(mktemp -d /tmp/nats-replica.XXXXXX)
PIDS=()
trap 'for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; rm -rf "$WORK"' EXIT
port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
up() { for _ in $(seq 1 100); do (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null && return; sleep 0.1; done; echo "port $1 never opened" >&2; exit 1; }
start_replica() { # gallery name → sets RPID and SECS (spawn to LISTEN)
  local t0; t0=$(date +%s.%N)
  "$BIN" serve --model "$MODEL" --gallery "$1" --listen 127.0.0.1:0 >"$WORK/$2.out" 2>"$WORK/$2.err" &
  RPID=$!; PIDS+=("$RPID")
  for _ in $(seq 1 36000); do grep -q '^LISTEN ' "$WORK/$2.out" 2>/dev/null && break; sleep 0.01; done
  grep -q '^LISTEN ' "$WORK/$2.out" || { echo "replica $2 never listened" >&2; cat "$WORK/$2.err" >&2; exit 1; }
  SECS=$(python3 -c "import time; print(round(time.time() - $t0, 3))")
}
p=$(port); nats-server -js -a 127.0.0.1 -p "$p" -sd "$WORK/store" >/dev/null 2>&1 & PIDS+=($!); up "$p"
G="nats://127.0.0.1:$p/start"
start_replica "nats://127.0.0.1:$p/empty" empty; empty_s=$SECS
kill -TERM "$RPID"
start_replica "$G" a
URL="http://$(awk '/^LISTEN /{print $2}' "$WORK/a.out")"
"$LOAD" adds "$URL" "$ADDS" >"$WORK/adds.json"
start_replica "$G" b; full_s=$SECS
URLB="http://$(awk '/^LISTEN /{print $2}' "$WORK/b.out")"
entries=$(python3 -c "import json,urllib.request; h=json.load(urllib.request.urlopen('$URLB/v1/health')); print(h.get('entries', h.get('gallery', {}).get('entries')))")
printf '{"adds":%s,"empty_stream_s":%s,"full_stream_s":%s,"replica_b_entries":%s,"enrol":%s}\n' \
  "$ADDS" "$empty_s" "$full_s" "$entries" "$(cat "$WORK/adds.json")"
