#!/usr/bin/env bash
# `make demo`: the main job on the embedded default. Until the simulator and replay land,
# it archives a real video (OpenCV's vtest.avi, from Debian's opencv-doc) as a session and
# shows what the archive holds.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
SITECAP="${CARGO_TARGET_DIR:-$ROOT/target}/release/sitecap"
VIDEO=/usr/share/doc/opencv-doc/examples/data/vtest.avi
OUT="$ROOT/out/demo"

[ -f "$VIDEO" ] || { echo "demo: $VIDEO is missing; run 'make setup' (it installs opencv-doc)" >&2; exit 1; }
mkdir -p "$OUT/sessions"

ms() { echo $(( $(date +%s%N) / 1000000 )); }
t0=$(ms)
echo "== sitecap ingest: $VIDEO -> $OUT/sessions"
session=$("$SITECAP" ingest --site examples/site.toml --out "$OUT/sessions" --skip-existing "$VIDEO" | tail -n 1)
t1=$(ms)
echo
echo "== sitecap inspect $session"
"$SITECAP" inspect "$session"
t2=$(ms)
echo
echo "demo: ingest took $(( t1 - t0 )) ms, inspect $(( t2 - t1 )) ms"
echo "demo: the session is $session"
echo "demo: open it in Foxglove (File > Open local file) to see the camera on /cam/cctv1/image"
