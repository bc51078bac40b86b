"""calibgraph: calibrate drone and robot sensors from real logs, as factor graphs on GTSAM.

Folders of the source tree and the modules they become:

- ``factors/``   -> ``calibgraph.factors``    measurement models as GTSAM factors
- ``readers/``   -> ``calibgraph.readers``    log and table readers, producing a :class:`Dataset`
- ``pipelines/`` -> ``calibgraph.pipelines``  stages over one dataset, and the pipelines built of them
- ``configs/``   -> ``calibgraph.configs``    the YAML configs the CLI runs
- ``cpp/``       -> ``calibgraph._core``      the C++ kernels
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("calibgraph")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
