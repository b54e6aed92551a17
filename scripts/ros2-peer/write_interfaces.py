"""Writes the ROS 2 Jazzy message definitions condex-ros2 carries (crates/condex-ros2/interfaces/)
from rosbags' Jazzy type store, and prints each one's RIHS01 hash by rosbags.

    target/ros2-peer/venv/bin/python scripts/ros2-peer/write_interfaces.py

Run again only to add a type; the files are committed. condex_msgs is condex's own package and
is written by hand.
"""

import sys
from pathlib import Path

from jazzy_msgs import STORE, TYPES, write_msgs



def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "crates/condex-ros2/interfaces")
    for name, path in sorted(write_msgs(out, TYPES).items()):
        print(path, STORE.hash_rihs01(name))


if __name__ == "__main__":
    main()
