#!/usr/bin/env bash
# One idempotent set-up step for a fresh Debian machine (run as root, or with sudo available).
# Installs the Debian packages sitecap builds against, a project-local Python virtual
# environment for the interop tests, and ONNX Runtime's shared library from the PyPI wheel.
# Everything project-local lands in .sitecap/ (git-ignored). Re-running it is cheap: each
# step checks what is already there.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
LOCAL="$ROOT/.sitecap"
ORT_VERSION="1.31.1"
ORT_DIR="$LOCAL/onnxruntime"
VENV="$LOCAL/venv"
PYTHON="${PYTHON:-python3}"
mkdir -p "$LOCAL"

say() { printf 'setup: %s\n' "$*" >&2; }

# 1. Debian packages. opencv-doc carries the real sample videos the demo and tests ingest;
#    chromium renders the HTML audit report in its test (headless). GStreamer's RTSP server
#    (through Debian's own python3-gi) is the real camera `sitecap record`'s tests talk to.
DEB_PACKAGES=(libopencv-dev clang libclang-dev pkg-config opencv-doc chromium ffmpeg libavcodec-dev libavformat-dev libavutil-dev libswscale-dev libavfilter-dev libavdevice-dev libswresample-dev
  gir1.2-gst-rtsp-server-1.0 gstreamer1.0-rtsp gstreamer1.0-plugins-good gstreamer1.0-plugins-bad gstreamer1.0-plugins-ugly gstreamer1.0-libav python3-gi)
missing=()
for p in "${DEB_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  say "installing Debian packages: ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# 2. Python virtual environment with the independent readers the tests use, Ray for the
#    fleet tests and bench (docs/fleet.md), and maturin, which builds the sitecap wheel.
PY_PACKAGES=(mcap==1.6.0 mcap-protobuf-support==0.6.0 protobuf pyarrow numpy pycocotools==2.0.11 'moto[server]==5.2.7' boto3==1.45.1
  'ray==2.60.0' maturin==1.16.0)
stamp="$VENV/.sitecap-packages"
want="${PY_PACKAGES[*]}"
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  say "creating Python environment in $VENV"
  "$PYTHON" -m venv "$VENV"
  "$VENV/bin/pip" install -q --disable-pip-version-check "${PY_PACKAGES[@]}"
  echo "$want" > "$stamp"
fi

# 3. ONNX Runtime's shared library, taken from the PyPI wheel (no other download source).
lib="$ORT_DIR/libonnxruntime.so.$ORT_VERSION"
if [ ! -f "$lib" ]; then
  say "fetching onnxruntime==$ORT_VERSION wheel for its shared library"
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' EXIT
  "$VENV/bin/pip" download -q --disable-pip-version-check --no-deps -d "$tmp" "onnxruntime==$ORT_VERSION"
  wheel="$(ls "$tmp"/onnxruntime-*.whl)"
  "$VENV/bin/python" - "$wheel" "$tmp/x" <<'PY'
import sys, zipfile
zipfile.ZipFile(sys.argv[1]).extractall(sys.argv[2])
PY
  mkdir -p "$ORT_DIR"
  cp "$tmp/x/onnxruntime/capi/libonnxruntime.so.$ORT_VERSION" "$lib.tmp"
  mv "$lib.tmp" "$lib"
fi
say "ready: ONNX Runtime at $lib, Python at $VENV/bin/python"
