#!/usr/bin/env bash
# `make demo`: the main job on the embedded default, end to end. Simulates the busy-site
# scenario (a session and its exact ground truth), replays it with reference detectors v1
# and v2, with reference-v3 (v2, machines at their footprint centre) and with the full
# roadmap (v2, the trajectory model, relations, the pose lifter v3 and the ISO/TS 15066 force
# check; its 2D keypoints from the ground truth), scores the runs, compares v2 with v3 (the
# newest version against the one before), writes the signed HTML audit report, and verifies
# every signature, and monitors 5 s of the UAV's frames live as a camera. Everything goes to out/demo/ (made afresh each time; the environment
# variable SITECAP_DEMO_OUT names another folder).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
SITECAP="${CARGO_TARGET_DIR:-$ROOT/target}/release/sitecap"
OUT="${SITECAP_DEMO_OUT:-$ROOT/out/demo}"

# Only a folder an earlier demo made is ever deleted.
if [ -e "$OUT" ] && [ ! -f "$OUT/.sitecap-demo" ] && [ "$OUT" != "$ROOT/out/demo" ]; then
  echo "demo: $OUT exists and is not a demo folder; not deleting it (set SITECAP_DEMO_OUT)" >&2
  exit 1
fi
rm -rf "$OUT"
mkdir -p "$OUT"
touch "$OUT/.sitecap-demo"
ms() { echo $(( $(date +%s%N) / 1000000 )); }
TIMES=()
step() {  # step NAME command...: runs and times it; its stdout to stderr, the last line in $LAST
  local name="$1"; shift
  echo "== $name" >&2
  local t0; t0=$(ms)
  local out
  out=$("$@")
  printf '%s\n' "$out" >&2
  LAST=$(printf '%s\n' "$out" | tail -n 1)
  TIMES+=("$(printf '%-42s %7.1f s' "$name" "$(echo "$(( $(ms) - t0 ))" | awk '{print $1/1000}')")")
}

step "simulate busy-site (seed 1)" "$SITECAP" simulate --scenario busy-site --seed 1 --out "$OUT/sim" --export-yolo "$OUT/yolo"
SESSION=$(ls "$OUT"/sim/*.mcap | grep -v '\.gt\.mcap$')
GT=$(ls "$OUT"/sim/*.gt.mcap)
step "replay with detector v1" "$SITECAP" replay --session "$SESSION" --pipeline examples/pipeline-v1.toml --out "$OUT/runs"
RUN_V1="$LAST"
step "replay with detector v2" "$SITECAP" replay --session "$SESSION" --pipeline examples/pipeline-v2.toml --out "$OUT/runs"
RUN_V2="$LAST"
step "replay with reference-v3 (footprint centres)" "$SITECAP" replay --session "$SESSION" --pipeline examples/pipeline-v3.toml --out "$OUT/runs"
RUN_V3="$LAST"
step "replay the full roadmap" "$SITECAP" replay --session "$SESSION" --pipeline examples/pipeline-full-pose3.toml --keypoints-from "$GT" --out "$OUT/runs"
RUN_RM="$LAST"
# Live (docs/monitor.md): the first 5 s of the UAV's frames as an H.264 camera file, played
# in real time into `sitecap monitor`, which records it and prints each verdict change.
mkdir -p "$OUT/live"
ls "$OUT"/yolo/images/*/*.jpg | awk -F/ '{print $NF" "$0}' | sort | sed -n '1,50p' | cut -d' ' -f2 | xargs cat |
  ffmpeg -hide_banner -loglevel error -y -f image2pipe -framerate 10 -i - -c:v libx264 -preset veryfast -g 10 -bf 0 -pix_fmt yuv420p "$OUT/live/uav1.mp4"
step "monitor live (5 s camera file, detector v2)" "$SITECAP" monitor --pipeline examples/pipeline-v2.toml --site examples/site.toml --out "$OUT/live/rec" cctv1="$OUT/live/uav1.mp4"
step "keygen (the demo's signing key)" "$SITECAP" keygen --out "$OUT/keys/demo-key"
KEY="$OUT/keys/demo-key"
step "metrics of the four runs" "$SITECAP" metrics --run "$RUN_V1" "$RUN_V2" "$RUN_V3" "$RUN_RM" --gt "$GT" --out "$OUT/metrics" --sign-key "$KEY"
step "compare v2 with v3" "$SITECAP" compare --a "$RUN_V2" --b "$RUN_V3" --gt "$GT" --out "$OUT/compare" --sign-key "$KEY"
step "report (HTML, signed)" "$SITECAP" report --metrics "$OUT/metrics" --compare "$OUT/compare" --out "$OUT/report/report.html" --sign-key "$KEY"
for d in metrics compare report; do
  step "verify-report $d" "$SITECAP" verify-report "$OUT/$d" --pub "$KEY.pub"
done
step "verify the v1 run (re-run, bit for bit)" "$SITECAP" verify "$RUN_V1"
# The archive: everything above into a local content-addressed store (docs/archive.md).
STORE="$OUT/store"
export SITECAP_CATALOG="$OUT/store-catalog.sqlite"
step "archive init (a local store)" "$SITECAP" archive init "$STORE"
step "archive push (session, truth, runs, metrics, compare, report)" "$SITECAP" archive push --archive "$STORE" \
  "$SESSION" "$GT" "$RUN_V1" "$RUN_V2" "$RUN_V3" "$RUN_RM" "$OUT/metrics" "$OUT/compare" "$OUT/report"
REPORT_ID=$(sha256sum "$OUT/report/manifest.json" | cut -d' ' -f1)

cat >&2 <<TXT

demo: done. Step times on this machine:
$(printf '  %s\n' "${TIMES[@]}")

  session        $SESSION
  ground truth   $GT
  runs           $RUN_V1 (v1)
                 $RUN_V2 (v2)
                 $RUN_V3 (reference-v3: v2, machines at their footprint centre)
                 $RUN_RM (full roadmap: v2, trajectory model, relations, pose and force)
  metrics        $OUT/metrics/ (Parquet per run, signed manifest)
  comparison     $OUT/compare/ (compare_summary.parquet, regressions.parquet, compare.json)
  report         $OUT/report/report.html (open it in any browser; no network needed)
  live           $OUT/live/rec/ (the monitored segment and its run, equal to its replay)
  public key     $KEY.pub (auditors: sitecap verify-report DIR --pub $KEY.pub)

Foxglove: File > Open local file, select the session and a run together. The image panel
shows /cam/uav1/image; pick /cam/uav1/overlay in its annotations to see boxes, track ids,
the footing's anchors and hazard zones coloured by verdict; the 3D panel shows
/run/uav1/scene (positions and zones on the ground, frame ground/uav1).

  archive        $STORE (sitecap archive ls|find|show --archive $STORE)

The report's lineage, from the archive (sitecap archive show --archive $STORE $REPORT_ID):
TXT
"$SITECAP" archive show --archive "$STORE" "$REPORT_ID" >&2
echo "$OUT/report/report.html"
