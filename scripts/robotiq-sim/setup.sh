#!/usr/bin/env bash
# Installs the Robotiq 2F gripper model the Robotiq backend is tested against, offline-ready:
#   pymodbus 3.16.1 (BSD): the Modbus RTU server under scripts/robotiq-sim/serve.py;
#   pyrobotiqgripper 3.3.14: an independent driver, to check the model's register meaning
#     (scripts/robotiq-sim/check_drivers.py).
# Into target/robotiq-sim/ (or $CONDEX_ROBOTIQ_SIM_DIR): venv/. About 60 MB, 10 s.
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
dir="${CONDEX_ROBOTIQ_SIM_DIR:-$repo/target/robotiq-sim}"
mkdir -p "$dir"
if [ ! -x "$dir/venv/bin/python" ]; then
  python3 -m venv "$dir/venv"
fi
"$dir/venv/bin/pip" install --quiet --disable-pip-version-check pymodbus==3.16.1 pyserial==3.5 pyrobotiqgripper==3.3.14
"$dir/venv/bin/python" -c 'import pymodbus, pyrobotiqgripper; print("robotiq-sim ready: pymodbus", pymodbus.__version__)'
echo "installed in $dir"
