#!/usr/bin/env python3
"""Rewrite the wheel builder's paths in the ROS 2 wheels' exported CMake files.

The ros-jazzy-* wheels ship ``<prefix>/share/*/cmake/*.cmake`` files that name the
machine that built them (``/opt/python/cp311-cp311/...``). CMake's generate step fails
on those paths when a rosidl package is built against the wheels. This rewrites them,
in place and only inside the given environment, to this interpreter's include directory
and the environment's numpy include directory. Running it again changes nothing.

Usage: <venv>/bin/python tools/fix_ros_cmake_paths.py [PREFIX]   (PREFIX defaults to sys.prefix)
"""
from __future__ import annotations

import glob
import os
import sys
import sysconfig

OLD_PY_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
OLD_NP_INCLUDE = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"


def main(argv: list[str]) -> int:
    prefix = os.path.abspath(argv[1] if len(argv) > 1 else sys.prefix)
    if os.path.realpath(prefix) != os.path.realpath(sys.prefix):
        print(f"fix_ros_cmake_paths: run it with {prefix}/bin/python, not {sys.executable}",
              file=sys.stderr)
        return 2
    py_include = sysconfig.get_paths()["include"]
    try:
        import numpy
    except ImportError:
        print("fix_ros_cmake_paths: numpy is not installed in this environment", file=sys.stderr)
        return 2
    np_include = numpy.get_include()
    for path, what in ((py_include, "Python include"), (np_include, "numpy include")):
        if not os.path.isdir(path):
            print(f"fix_ros_cmake_paths: {what} directory {path} does not exist", file=sys.stderr)
            return 2
    changed = 0
    for fn in sorted(glob.glob(os.path.join(prefix, "share", "*", "cmake", "*.cmake"))):
        with open(fn, encoding="utf-8") as f:
            text = f.read()
        # numpy first: it is longer and does not contain the Python include as a prefix,
        # but keep the order explicit anyway.
        new = text.replace(OLD_NP_INCLUDE, np_include).replace(OLD_PY_INCLUDE, py_include)
        if new != text:
            tmp = fn + ".tmp"
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(new)
            os.replace(tmp, fn)
            changed += 1
    print(f"fix_ros_cmake_paths: {changed} file(s) rewritten under {prefix}/share "
          f"(python include {py_include}, numpy include {np_include})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
