"""ROS 2 Jazzy message definitions in .msg syntax, from rosbags' Jazzy type store (fields and
constants, no comments): what the ROS 2 test peer hands zenoh-ros2-sdk instead of letting it fetch
them from git, and what write_interfaces.py wrote into crates/condex-ros2/interfaces/.
"""

from pathlib import Path

from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.base import Nodetype

STORE = get_typestore(Stores.ROS2_JAZZY)

# The types condex speaks (and every type they use).
TYPES = [
    "std_msgs/msg/String",
    "std_msgs/msg/Float64",
    "sensor_msgs/msg/JointState",
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CameraInfo",
    "tf2_msgs/msg/TFMessage",
    "visualization_msgs/msg/MarkerArray",
    "trajectory_msgs/msg/JointTrajectory",
]


def type_text(name: str, package: str) -> str:
    pkg, _, short = name.split("/")
    return short if pkg == package else f"{pkg}/{short}"


def field_text(desc, package: str) -> str:
    kind, rest = desc
    if kind == Nodetype.BASE:
        base, bound = rest
        return f"string<={bound}" if base == "string" and bound else base
    if kind == Nodetype.NAME:
        return type_text(rest, package)
    (inner, count) = rest
    element = field_text(inner, package)
    if kind == Nodetype.ARRAY:
        return f"{element}[{count}]"
    return f"{element}[<={count}]" if count else f"{element}[]"



def write_msgs(out: Path, types: list[str]) -> dict[str, Path]:
    """Writes each type and every type it uses as out/<package>/msg/<Name>.msg."""
    todo, written = list(types), {}
    while todo:
        name = todo.pop()
        if name in written:
            continue
        package = name.split("/")[0]
        consts, fields = STORE.fielddefs[name]
        lines = [f"{ctype} {cname}={value!r}" if ctype == "string" else f"{ctype} {cname}={value}" for cname, ctype, value in consts]
        if lines:
            lines.append("")
        for fname, desc in fields:
            lines.append(f"{field_text(desc, package)} {fname}")
            inner = desc[1][0] if desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE) else desc
            if inner[0] == Nodetype.NAME:
                todo.append(inner[1])
        path = out / f"{name}.msg"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(lines) + "\n")
        written[name] = path
    return written
