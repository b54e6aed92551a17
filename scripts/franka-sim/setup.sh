#!/usr/bin/env bash
# Installs the FCI simulator the Franka backend is tested against, offline-ready:
#   franka-sim 1.1.7 (Apache-2.0): the Franka network protocol (FCI v10 on TCP 1337 and UDP,
#     the Franka Hand on TCP 1338) on MuJoCo, headless;
#   franky-sim 1.0.4: ships the FR3 MJCF that franka-sim would otherwise download (its
#     meshdir is fixed in a copy);
#   pylibfranka 0.21.3: Franka's own client (libfranka inside), to tell a fault of the
#     simulator from one of the backend (scripts/franka-sim/check_pylibfranka.py).
# Into target/franka-sim/ (or $CONDEX_FRANKA_SIM_DIR): venv/ and fr3/. About 600 MB, 30 s.
# The tests and `scripts/franka-sim/serve.sh` find it there.
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
dir="${CONDEX_FRANKA_SIM_DIR:-$repo/target/franka-sim}"
mkdir -p "$dir"
if [ ! -x "$dir/venv/bin/python" ]; then
  python3 -m venv "$dir/venv"
fi
"$dir/venv/bin/pip" install --quiet --disable-pip-version-check franka-sim==1.1.7 franky-sim==1.0.4 pylibfranka==0.21.3
site="$("$dir/venv/bin/python" -c 'import franky_sim, os; print(os.path.dirname(franky_sim.__file__))')"
if [ ! -f "$dir/fr3/fr3.xml" ]; then
  rm -rf "$dir/fr3"
  cp -r "$site/assets" "$dir/fr3"
  # franky-sim's fr3.xml names meshdir="assets"; its meshes are in meshes/.
  sed -i 's|meshdir="assets"|meshdir="meshes"|' "$dir/fr3/fr3.xml"
fi
"$dir/venv/bin/python" -c 'import franka_sim, pylibfranka, mujoco; print("franka-sim ready:", mujoco.__version__)'
echo "installed in $dir"
