#!/usr/bin/env bash
# Enrolments/s into a replicated gallery (#17) beside the file gallery, same
# run: one client (examples/daemon_load.rs `adds`) adds ADDS entries by
# codes, each acknowledged before the next, into
#   1. `scantag serve --gallery FILE` (WAL, fsync per write),
#   2. `scantag serve --gallery nats://…/bench` on one `nats-server -js`
#      (acknowledged once JetStream stored it and this replica applied it),
#   3. the same on a three-node JetStream cluster, the stream with 3 replicas.
#
#   cargo build --release --bin scantag --example daemon_load
#   bash benches/nats_gallery.sh target/release/scantag target/release/examples/daemon_load [ADDS]
#
# Needs nats-server (Debian package) on PATH. Prints one JSON line per case.
set -euo pipefail
BIN=$(realpath "$1")
LOAD=$(realpath "$2")
ADDS=${3:-5000}
MODEL=${MODEL:-models/small-views-sw30}
WORK=$(mktemp -d /tmp/nats-gallery.XXXXXX)
PIDS=()
trap 'for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; rm -rf "$WORK"' EXIT
port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
up() { for _ in $(seq 1 100); do (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null && return; sleep 0.1; done; echo "port $1 never opened" >&2; exit 1; }
serve() { # gallery [replicas] → URL
  "$BIN" serve --model "$MODEL" --gallery "$1" --gallery-replicas "${2:-1}" --listen 127.0.0.1:0 >"$WORK/serve.out" 2>"$WORK/serve.err" &
  SPID=$!
  for _ in $(seq 1 600); do grep -q '^LISTEN ' "$WORK/serve.out" 2>/dev/null && break; sleep 0.1; done
  URL="http://$(awk '/^LISTEN /{print $2}' "$WORK/serve.out")"
}
case_() { # name gallery [replicas]
  serve "$2" "${3:-1}"
  printf '{"case":"%s",' "$1"; "$LOAD" adds "$URL" "$ADDS" | sed 's/^{//'
  kill -TERM "$SPID"; wait "$SPID" || true
}
case_ file "$WORK/g.gallery"
p=$(port); nats-server -js -a 127.0.0.1 -p "$p" -sd "$WORK/one" >/dev/null 2>&1 & PIDS+=($!); up "$p"
case_ nats-1-node "nats://127.0.0.1:$p/bench"
ports=(); cports=(); for i in 0 1 2; do ports+=("$(port)"); cports+=("$(port)"); done
for i in 0 1 2; do
  routes=""; for j in 0 1 2; do [ "$j" != "$i" ] && routes="$routes nats://127.0.0.1:${cports[$j]},"; done
  printf 'server_name: n%s\nlisten: 127.0.0.1:%s\njetstream { store_dir: "%s" }\ncluster { name: c, listen: 127.0.0.1:%s, routes: [%s] }\n' \
    "$i" "${ports[$i]}" "$WORK/n$i" "${cports[$i]}" "${routes%,}" >"$WORK/n$i.conf"
  nats-server -c "$WORK/n$i.conf" >/dev/null 2>&1 & PIDS+=($!)
done
for i in 0 1 2; do up "${ports[$i]}"; done
case_ nats-3-nodes-r3 "nats://127.0.0.1:${ports[0]},127.0.0.1:${ports[1]},127.0.0.1:${ports[2]}/bench" 3
