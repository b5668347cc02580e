#!/usr/bin/env bash
# The main job of `make demo`: localize the robot of a sample log and score it against its
# motion-capture ground truth. Usage: scripts/demo.sh VENV_BIN OUT_DIR
set -euo pipefail
BIN=${1:-.venv/bin}
OUT=${2:-demo_out}
LOG=sample_logs/kinect-line.mcap
mkdir -p "$OUT"
"$BIN/scanloc" info "$LOG" | tee "$OUT/info.txt"
"$BIN/scanloc" run "$LOG" --pipeline icp --map sample_logs/kinect-line.map.ply --out "$OUT/run"
"$BIN/scanloc" eval "$OUT/run" --gt "$LOG:/mocap/pose" --json "$OUT/eval.json" --plot "$OUT/eval_plots" \
    | tee "$OUT/eval.txt"
echo "demo outputs in $OUT/: run/ (trajectories, covariances, gains, diagnostics, plots), eval.json, eval_plots/"
