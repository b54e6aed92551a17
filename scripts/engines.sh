#!/usr/bin/env bash
# Regenerates the two-engine figures of docs/results.md into docs/results/: the Letters and
# Bottles collections relabeled in MuJoCo on the same grasps, their agreement with rapier and
# the shipped checkpoints' error curves on both engines' labels (`condex eval engines`, CC
# objects), and the engines' throughput side by side with PyBullet's (`condex bench sim`).
# Installs MuJoCo 3.17.0 and PyBullet 3.2.7 into target/ first, builds with `--features
# mujoco`, and makes data/ (seed 0) when it lacks the collections. About 30 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/mujoco/setup.sh
scripts/pybullet/setup.sh
export MUJOCO_DYNAMIC_LINK_DIR="$PWD/target/mujoco/lib"
cargo build --release -p condex-cli --features mujoco
B=target/release/condex
OUT=docs/results
mkdir -p data "$OUT"
for d in letters bottles; do
  [ -f "data/$d-objects/objects.json" ] || $B objects generate --dataset "$d" --out "data/$d-objects"
  $B collect --objects "data/$d-objects" --out "data/$d-trials"   # resumes; a no-op when complete
  $B eval engines --data "data/$d-trials" --split cc --out "$OUT"  # relabels into data/$d-trials-mujoco
done
$B bench sim --objects 40 --pybullet target/pybullet/venv/bin/python --out "$OUT/bench-sim-letters.json"
$B bench sim --objects 40 --dataset bottles --out "$OUT/bench-sim-bottles.json"
