#!/usr/bin/env bash
# Installs what the RealSense backend's camera process runs on, into target/realsense/venv
# (or $CONDEX_REALSENSE_DIR/venv), offline-ready:
#   pyrealsense2 2.59.1.11053 (Apache-2.0): Intel's official wheel, librealsense 2.59 inside;
#   iceoryx2 0.10.0: iceoryx2's Python bindings, the same version as the Rust side's;
#   numpy (the test recordings' synthetic frames).
# librealsense needs libusb-1.0 at run time (Debian: libusb-1.0-0), installed here when
# missing and this runs as root. A real camera also needs librealsense's udev rules
# (docs/hardware.md). About 140 MB, 20 s.
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
dir="${CONDEX_REALSENSE_DIR:-$repo/target/realsense}"
if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then
  as_root=""
  if [ "$(id -u)" != 0 ]; then
    if sudo -n true 2>/dev/null; then
      as_root="sudo -n"
    else
      echo "librealsense needs libusb-1.0: sudo apt-get install libusb-1.0-0" >&2
      exit 1
    fi
  fi
  $as_root apt-get install -y -q libusb-1.0-0 >/dev/null || { $as_root apt-get update -q >/dev/null && $as_root apt-get install -y -q libusb-1.0-0 >/dev/null; }
fi
mkdir -p "$dir"
if [ ! -x "$dir/venv/bin/python" ]; then
  python3 -m venv "$dir/venv"
fi
"$dir/venv/bin/pip" install --quiet --disable-pip-version-check pyrealsense2==2.59.1.11053 iceoryx2==0.10.0 numpy==2.4.6
"$dir/venv/bin/python" -c 'import pyrealsense2, iceoryx2; print("realsense ready: librealsense", pyrealsense2.__version__)'
echo "installed in $dir"
