#!/usr/bin/env bash
# Installs the MuJoCo library the `mujoco` cargo feature links against, offline-ready:
#   mujoco 3.17.0 (Apache-2.0) from PyPI: its wheel ships libmujoco.so.3.17.0, which needs
#   only libc, libm, libdl, libpthread and librt at run time.
# Into target/mujoco/ (or $CONDEX_MUJOCO_DIR): venv/ and lib/ (libmujoco.so and
# libmujoco.so.3.17.0, links into the wheel). About 120 MB, 15 s.
# Then build with:
#   MUJOCO_DYNAMIC_LINK_DIR="$PWD/target/mujoco/lib" cargo build --features mujoco
# The binary finds the library through the run path the build records.
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
dir="${CONDEX_MUJOCO_DIR:-$repo/target/mujoco}"
mkdir -p "$dir"
if [ ! -x "$dir/venv/bin/python" ]; then
  python3 -m venv "$dir/venv"
fi
"$dir/venv/bin/pip" install --quiet --disable-pip-version-check mujoco==3.17.0
site="$("$dir/venv/bin/python" -c 'import mujoco, os; print(os.path.dirname(mujoco.__file__))')"
lib="$site/libmujoco.so.3.17.0"
[ -f "$lib" ] || { echo "the mujoco 3.17.0 wheel has no $lib" >&2; exit 1; }
mkdir -p "$dir/lib"
ln -sf "$lib" "$dir/lib/libmujoco.so.3.17.0"
ln -sf libmujoco.so.3.17.0 "$dir/lib/libmujoco.so"
"$dir/venv/bin/python" -c 'import mujoco; print("mujoco ready:", mujoco.__version__)'
echo "MUJOCO_DYNAMIC_LINK_DIR=$dir/lib"
