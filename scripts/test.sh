#!/usr/bin/env bash
# The project's test command (README "Tests"). Needs the Rust toolchain and,
# for the Open3D parity check, python3 with open3d-cpu, numpy and scipy
# (`.ci/run` installs them). Every step must pass; nothing is skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
step() { printf '\n== [%s, %ds in] %s\n' "$(date +%T)" "$SECONDS" "$*"; }

step "cargo fmt --check"
cargo fmt --all -- --check
step "cargo clippy (all targets, warnings denied)"
cargo clippy --workspace --all-targets -- -D warnings
step "cargo test --workspace (builds firmware-sim too: the serial tests drive it)"
cargo test --workspace --no-run
cargo test --workspace
step "fuzzing the parsers (tests/fuzz_parsers.rs: 20 s a target, address space capped at 1 GiB)"
# The cap makes an oversized reservation abort the binary instead of
# succeeding quietly (#14). `cargo test` above built the binary: only the
# prebuilt test runs under the cap, cargo itself stays outside it.
fuzz_bin=$(cargo test --test fuzz_parsers --no-run --message-format=json 2>/dev/null | python3 -c '
import json, sys
for m in map(json.loads, sys.stdin):
    if m.get("executable") and m["target"]["name"] == "fuzz_parsers":
        print(m["executable"])')
FUZZ_SECONDS=20 prlimit --as=$((1 << 30)) -- "$fuzz_bin" --test-threads=2
step "the embedded build: no training framework, no HTTP stack"
cargo check --no-default-features
step "benches type-check without burn or the daemon (clippy above checked them with both)"
# `cargo check`, not `cargo bench --no-run`: that made a release build of
# every dependency (CI's slowest step) and proves nothing the check does not.
cargo check --workspace --benches --no-default-features
step "DepthAI source type-checks (bindings only, no DepthAI-Core)"
cargo check --no-default-features --features depthai-no-native
step "cargo doc (warnings denied)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps
step "Open3D parity (tests/open3d/parity.py)"
# target/debug/scantag is the binary `cargo test` built for the CLI tests
# (default features). `cargo build --bin scantag` would recompile many
# dependencies: without dev-dependencies their features unify differently.
test -x target/debug/scantag || cargo build --bin scantag
python3 tests/open3d/parity.py --bin target/debug/scantag
step "PLY/PCD files to and from Open3D (tests/open3d/interop.py)"
python3 tests/open3d/interop.py --bin target/debug/scantag
step "LBO spectra vs libigl + scipy (tests/spectrum/libigl_check.py)"
digits=$(mktemp -d)
mnist=$(bash scripts/fetch-mnist.sh)
target/debug/scantag data digits --mnist "$mnist" --n 1100 --out "$digits/ds" --quiet >/dev/null
for id in 3 700 1050 1099; do target/debug/scantag data mesh "$digits/ds" --id "$id" --out "$digits/digit-$id.obj" >/dev/null; done
python3 tests/spectrum/libigl_check.py --bin target/debug/scantag --digits "$digits"
step "Table 1's classifier vs scikit-learn (scripts/classify_check.py)"
target/debug/scantag eval classify --model models/small-digits --data "$digits/ds" --train 1000 --test 200 --codes "$digits/codes.jsonl" --json > "$digits/table.json"
python3 scripts/classify_check.py "$digits/codes.jsonl" --scantag "$digits/table.json"
target/debug/scantag eval classify --model models/small-digits --data "$digits/ds" --train 800 --validation 150 --codes "$digits/vcodes.jsonl" --json > "$digits/vtable.json"
python3 scripts/classify_check.py "$digits/vcodes.jsonl" --scantag "$digits/vtable.json"
if target/debug/scantag eval classify --model models/small-digits --data "$digits/ds" --train 900 --validation 150 2>/dev/null; then
  echo "eval classify accepted validation digits that overlap the classifier's" >&2; exit 1
fi
rm -rf "$digits"
step "encoder.onnx / decoder.onnx: onnx.checker + onnxruntime vs tract (tests/model/onnx_check.py)"
python3 tests/model/onnx_check.py --bin target/debug/scantag
step "daemon responses vs docs/daemon-openapi.yaml (openapi-core; tests/daemon/openapi_check.py)"
python3 tests/daemon/openapi_check.py --bin target/debug/scantag
step "recordings in the standard MCAP readers (tests/recording/check_mcap.py)"
python3 tests/recording/check_mcap.py --bin=target/debug/scantag recordings/*.mcap
step "a tagged recording carries the published tag and ground-truth schemas (docs/*.schema.json) and its sensor transforms (/tf)"
tagged=$(mktemp -d)
sed -e 's#^kind = "jsonl"#kind = "mcap"#' -e "s#^path = \"-\"#path = \"$tagged/tagged.mcap\"#" pipelines/replay.toml > "$tagged/p.toml"
sed -i -e "s#\"recordings/#\"$PWD/recordings/#" -e "s#\"models/#\"$PWD/models/#" "$tagged/p.toml"
target/debug/scantag run "$tagged/p.toml" 2>/dev/null
python3 tests/recording/check_mcap.py --bin=target/debug/scantag --published-schemas "$tagged/tagged.mcap"
rm -rf "$tagged"
step "all checks passed"
