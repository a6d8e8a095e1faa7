"""espo_ros: safe reinforcement learning (ESPO) on ROS 2 Jazzy.

Importing the package names its version and pins torch's float kernels (below); the layers
are sub-packages
(see docs/architecture.md): ``contract``, ``envs``, ``config``, ``algo``, ``record``,
``run``, ``ros``. Entry points call :func:`espo_ros.envs.register_tasks` themselves.
"""

import os
from importlib.metadata import PackageNotFoundError, version

# The same seed gives the same run on any x86-64 CPU, not only on the same model: torch picks
# its vector kernels (AVX-512 or AVX2) and MKL its code path by the CPU, and those sum in
# other orders, so a run on an AVX-512 Xeon and one on an AVX2 EPYC part after a few updates
# (docs/testing.md, "Same seed, same run"). Both are read when torch first runs an op, so
# they are set here, before any espo_ros module imports torch; a value already set wins.
# Costs about 3% of a demo update.
FLOAT_KERNELS = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "COMPATIBLE"}
for _name, _value in FLOAT_KERNELS.items():
    os.environ.setdefault(_name, _value)

try:
    __version__ = version("espo_ros")  # package.xml is the one place it is written
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
