#!/usr/bin/env bash
# Installs the independent ROS 2 peer condex-ros2 is tested against, offline-ready:
#   eclipse-zenoh 1.10.2: the zenoh router (rmw_zenohd's role) and session;
#   zenoh-ros2-sdk 0.1.8 (Apache-2.0): ROS 2 publishers, subscribers and graph queries on
#     rmw_zenoh's keys, liveliness tokens and attachments;
#   rosbags 0.11.9 (Apache-2.0): the ROS 2 Jazzy message definitions, CDR and RIHS01 hashes.
# Into target/ros2-peer/ (or $CONDEX_ROS2_PEER_DIR): venv/. About 90 MB, 15 s.
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
dir="${CONDEX_ROS2_PEER_DIR:-$repo/target/ros2-peer}"
mkdir -p "$dir"
if [ ! -x "$dir/venv/bin/python" ]; then
  python3 -m venv "$dir/venv"
fi
"$dir/venv/bin/pip" install --quiet --disable-pip-version-check eclipse-zenoh==1.10.2 zenoh-ros2-sdk==0.1.8 rosbags==0.11.9
"$dir/venv/bin/python" -c 'import zenoh, zenoh_ros2_sdk, rosbags; print("ros2-peer ready: zenoh-ros2-sdk", zenoh_ros2_sdk.__version__)'
echo "installed in $dir"
