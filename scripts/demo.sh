#!/usr/bin/env bash
# The main job of `make demo`: run scanloc on a sample log and write real outputs.
# Usage: scripts/demo.sh VENV_BIN OUT_DIR
set -euo pipefail
BIN=${1:-.venv/bin}
OUT=${2:-demo_out}
mkdir -p "$OUT"
"$BIN/scanloc" info sample_logs/kinect-line.mcap | tee "$OUT/info.txt"
"$BIN/scanloc" info --json sample_logs/kinect-line.mcap > "$OUT/info.json"
echo "demo outputs in $OUT/"
