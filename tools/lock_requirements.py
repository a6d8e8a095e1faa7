#!/usr/bin/env python3
"""Write requirements.lock.txt from a working environment, installable with ``pip --no-deps``.

Plain ``pip freeze`` is not installable here: the ros-* wheels carry the egg-info of the
Python packages inside them (``rclpy``, ``rcutils``, ``std_msgs``, ``rosidl_parser`` ...),
and freeze lists those as if they were distributions on an index. This keeps only what pip
itself installed (``INSTALLER`` = pip), drops this project's own packages and pip, and keeps
setuptools (freeze omits it, but the editable install depends on its version). Local
version labels are dropped (``torch==2.13.0`` matches the local ``2.13.0+cpu`` wheel).

Usage: <venv>/bin/python tools/lock_requirements.py > requirements.lock.txt
"""
from __future__ import annotations

import json
import sys
from importlib import metadata

SKIP = {"pip", "espo-ros", "espo-msgs"}


def norm(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def main() -> int:
    lines = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"]
        if not name or norm(name) in SKIP:
            continue
        installer = (dist.read_text("INSTALLER") or "").strip()
        if installer != "pip":
            continue  # egg-info shipped inside another wheel, or installed by colcon/cmake
        direct = json.loads(dist.read_text("direct_url.json") or "{}")
        if direct.get("dir_info", {}).get("editable"):
            continue  # an editable checkout, not something an index provides
        version = dist.version.split("+", 1)[0]
        lines[norm(name)] = f"{name}=={version}"
    sys.stdout.write("".join(lines[k] + "\n" for k in sorted(lines)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
