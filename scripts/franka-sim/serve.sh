#!/usr/bin/env bash
# Runs franka-sim on 127.0.0.1 in the foreground, offline, enforcing the robot's motion limits
# and communication constraints like a real FR3. Extra arguments go to the server, e.g.
# `--gripper-object-width 0.03` (an object of that width between the fingers).
# Install it first: scripts/franka-sim/setup.sh.
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
dir="${CONDEX_FRANKA_SIM_DIR:-$repo/target/franka-sim}"
[ -x "$dir/venv/bin/python" ] || { echo "franka-sim is not installed in $dir: run scripts/franka-sim/setup.sh" >&2; exit 1; }
export FR3_MJCF="$dir/fr3/fr3.xml"
# Offline: git refuses any transport but local files (franka-sim clones a model repository
# only when FR3_MJCF is unset), and nothing lands outside $dir.
export GIT_ALLOW_PROTOCOL=file
export ROBOT_DESCRIPTIONS_CACHE="$dir/robot_descriptions_cache"
export PYTHONUNBUFFERED=1
exec "$dir/venv/bin/python" "$repo/scripts/franka-sim/serve.py" --enforce-motion-limits --enforce-comm-constraints "$@"
