"""espo_ros: safe reinforcement learning (ESPO) on ROS 2 Jazzy.

Importing the package does nothing but name its version; the layers are sub-packages
(see docs/architecture.md): ``contract``, ``envs``, ``config``, ``algo``, ``record``,
``run``, ``ros``. Entry points call :func:`espo_ros.envs.register_tasks` themselves.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("espo_ros")  # package.xml is the one place it is written
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
