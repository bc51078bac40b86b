"""Outputs written atomically: a whole results folder appears at once, or not at all."""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import yaml

from calibgraph.errors import CalibgraphError

MARKER = "calibration.yaml"


@contextmanager
def atomic_directory(target: Path, *, marker: str = MARKER) -> Iterator[Path]:
    """Yield a temporary folder beside ``target``; rename it to ``target`` if the block succeeds.

    An existing ``target`` is replaced only if it is empty or holds an earlier result (``marker``),
    so a mistyped ``--out`` never deletes a user's folder.
    """
    target = Path(target).absolute()
    if target.exists() and not target.is_dir():
        raise CalibgraphError(f"--out {target}: exists and is not a folder; choose a folder path")
    if target.is_dir() and any(target.iterdir()) and not (target / marker).exists():
        raise CalibgraphError(
            f"--out {target}: the folder is not empty and holds no earlier result ({marker}); choose a new folder"
        )
    created = [p for p in [target.parent, *target.parent.parents] if not p.exists()]
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))
    except OSError as exc:
        raise CalibgraphError(f"--out {target}: cannot write there ({exc.strerror})") from None
    try:
        yield tmp
        os.chmod(tmp, 0o755)
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
            os.rename(target, old / "previous")
            os.rename(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        for folder in created:  # deepest first: the parents this call made, now empty again
            try:
                folder.rmdir()
            except OSError:
                break
        raise


class _Dumper(yaml.SafeDumper):
    pass


def _represent_list(dumper: yaml.SafeDumper, data: list):
    # Short numeric lists (vectors, matrix rows) in flow style: [1.0, 2.0, 3.0].
    flow = len(data) <= 9 and all(isinstance(v, (int, float)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def dump_yaml(data: dict) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=120)
