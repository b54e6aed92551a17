#!/usr/bin/env bash
# Installs PyBullet 3.2.7 (zlib license; the engine the paper labeled Letters in) for
# `condex bench sim --pybullet target/pybullet/venv/bin/python`, which runs the grasp trial's
# protocol in it (scripts/pybullet/trials.py) beside rapier and MuJoCo.
# PyBullet 3.2.7's wheel is built against numpy 2 and will not import without it.
# Into target/pybullet/ (or $CONDEX_PYBULLET_DIR): venv/. About 120 MB, 15 s.
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
dir="${CONDEX_PYBULLET_DIR:-$repo/target/pybullet}"
mkdir -p "$dir"
if [ ! -x "$dir/venv/bin/python" ]; then
  python3 -m venv "$dir/venv"
fi
"$dir/venv/bin/pip" install --quiet --disable-pip-version-check pybullet==3.2.7 numpy==2.2.6
"$dir/venv/bin/python" -c 'import pybullet; print("pybullet ready:", pybullet.getAPIVersion())'
echo "python: $dir/venv/bin/python"
