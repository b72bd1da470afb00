#!/usr/bin/env bash
# Builds the sitecap wheel (maturin, through CARGO_TARGET_DIR so it is incremental), installs
# it into a fresh virtual environment with its `fleet` extra, and checks that the installed
# `sitecap` works (doctor finds the onnxruntime wheel's library), that `import sitecap`
# works, and that `sitecap fleet replay` of two simulated sessions into a local store writes
# the runs a local `sitecap replay` writes. Usage: scripts/check-wheel.sh [WORKDIR]
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
WORK="${1:-$(mktemp -d)}"
TARGET="${CARGO_TARGET_DIR:-$ROOT/target}"
say() { printf 'check-wheel: %s\n' "$*" >&2; }
mkdir -p "$WORK"

start=$(date +%s.%N)
# SITECAP_CARGO_LOCK=FILE serialises the build with other cargo runs on a shared machine.
(cd "$ROOT" && CARGO_TARGET_DIR="$TARGET" ${SITECAP_CARGO_LOCK:+flock "$SITECAP_CARGO_LOCK"} "$ROOT/.sitecap/venv/bin/maturin" build --release --locked --auditwheel skip \
  --out "$WORK/dist" >"$WORK/maturin.log" 2>&1) || { tail -30 "$WORK/maturin.log"; exit 1; }
say "wheel built (and the lock waited for) in $(echo "$(date +%s.%N) - $start" | bc) s: $(ls "$WORK"/dist/*.whl)"

python3 -m venv "$WORK/venv"
wheel="$(ls "$WORK"/dist/sitecap-*.whl)"
"$WORK/venv/bin/pip" install -q --disable-pip-version-check "$wheel[fleet]"
env -u ORT_DYLIB_PATH "$WORK/venv/bin/sitecap" doctor
"$WORK/venv/bin/python" -c "import sitecap; print('import sitecap:', sitecap.find_sitecap(), sitecap.ort_library())"

cd "$WORK"
export SITECAP_CATALOG="$WORK/catalog.sqlite" RAY_local_fs_capacity_threshold=0.999
S="$WORK/venv/bin/sitecap"
for seed in 1 2; do "$S" simulate --scenario "$ROOT/tests/data/fleet-short.toml" --seed $seed --out sim >/dev/null; done
"$S" archive init store >/dev/null
"$S" archive push --archive store sim/*.mcap >/dev/null
"$S" replay --session $(ls sim/*.mcap | grep -v '\.gt\.') --pipeline "$ROOT/examples/pipeline-v1.toml" \
  --models "$ROOT/models" --out local >/dev/null 2>&1
"$S" fleet replay --archive store --pipeline "$ROOT/examples/pipeline-v1.toml" --models "$ROOT/models" --workers 2
for f in local/*.mcap; do
  sha="$(sha256sum "$f" | cut -d' ' -f1)"
  [ -f "store/runs/$sha.mcap" ] || { say "run $f is not in the store byte for byte"; exit 1; }
done
say "ok: the installed sitecap and fleet replay work; the fleet's runs equal the local ones"
