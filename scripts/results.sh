#!/usr/bin/env bash
# Regenerates the paper's evaluation of the shipped checkpoints (models/) into docs/results/:
# error rate vs context count (Letters CC and IC, Bottles CC and IC), grasp accuracy in the
# physics simulator (Letters: 50 IC and CC objects x 30 grasps; Bottles: every test shape),
# regrasping in the same scene (Letters and Bottles CC: 50 objects x 4 scenes), each as JSON, a Markdown
# table and a PNG, and the hidden-physics ceiling of Letters and Bottles CC (CSV, JSON, Markdown). The datasets are made first when data/ lacks them
# (seed 0, as the checkpoints were trained). About an hour on 2 cores, release build.
#
#   bash scripts/results.sh            # everything
#   GRASP_COUNT=10 bash scripts/results.sh   # fewer objects for the grasp accuracy
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p condex-cli
B=target/release/condex
OUT=docs/results
COUNT=${GRASP_COUNT:-50}
mkdir -p data "$OUT"

dataset() { # name, generate flags...
  local name=$1; shift
  [ -f "data/$name-objects/objects.json" ] || $B objects generate "$@" --out "data/$name-objects"
  $B collect --objects "data/$name-objects" --out "data/$name-trials"   # resumes; a no-op when complete
}
dataset letters --dataset letters
dataset bottles --dataset bottles

for split in cc ic; do
  $B eval --data data/letters-trials --split "$split" --out "$OUT"
  $B eval --data data/bottles-trials --split "$split" --out "$OUT"
done
$B eval grasp --objects data/letters-objects --split test --count "$COUNT" --oracle --out "$OUT"
$B eval grasp --objects data/bottles-objects --split test --count 40 --oracle --out "$OUT"
$B eval regrasp --objects data/letters-objects --split cc --out "$OUT"
$B eval regrasp --objects data/bottles-objects --split cc --out "$OUT"
# What the outcome depends on that no network sees: the CSV (and its re-run summary), then the
# fits (numpy, scikit-learn, matplotlib: python3 -m venv /tmp/skvenv && /tmp/skvenv/bin/pip install numpy scikit-learn matplotlib).
PY=${CEILING_PYTHON:-/tmp/skvenv/bin/python}
for d in letters bottles; do
  $B eval ceiling --data "data/$d-trials" --objects "data/$d-objects" --split cc --out "$OUT"
  if [ -x "$PY" ]; then "$PY" scripts/ceiling.py "$OUT/ceiling-$d-cc.csv" --out "$OUT"; else echo "skipping scripts/ceiling.py: no $PY (CEILING_PYTHON=...)"; fi
done
echo "tables: $OUT/*.md"
