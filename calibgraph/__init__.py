"""calibgraph: calibrate drone and robot sensors from real logs, as factor graphs on GTSAM.

Folders of the source tree and the modules they become:

- ``factors/``   -> ``calibgraph.factors``    measurement models as GTSAM factors
- ``readers/``   -> ``calibgraph.readers``    log and table readers, producing a :class:`Dataset`
- ``pipelines/`` -> ``calibgraph.pipelines``  stages over one dataset, and the pipelines built of them
- ``configs/``   -> ``calibgraph.configs``    the YAML configs the CLI runs
- ``cpp/``       -> ``calibgraph._core``      the C++ kernels
"""

__version__ = "0.1.0"  # the one place the version is written (pyproject.toml reads it from here)

__all__ = ["__version__"]
