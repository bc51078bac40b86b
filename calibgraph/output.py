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
    """Yield a temporary folder; on success its content becomes ``target``'s, else it is removed.

    A new ``target``: the folder is made beside it and renamed to it (one atomic rename). An
    existing ``target`` (empty, or holding an earlier result: ``marker``; anything else is refused,
    so a mistyped ``--out`` never deletes a user's folder) is never renamed itself, since it may be a
    mount point: the result is staged inside it, the earlier entries are moved aside and the new
    ones moved in, each a rename on the target's own file system, and both staging folders removed.
    Whatever stops the block (an error, Ctrl-C, SIGTERM through :func:`terminate_as_interrupt`)
    leaves no temporary folder behind.
    """
    target = Path(target).absolute()
    if target.exists() and not target.is_dir():
        raise CalibgraphError(f"--out {target}: exists and is not a folder; choose a folder path")
    if target.is_dir() and any(not p.name.startswith(".calibgraph-") for p in target.iterdir()) and not (
            target / marker).exists():
        raise CalibgraphError(
            f"--out {target}: the folder is not empty and holds no earlier result ({marker}); choose a new folder"
        )
    existing = target.is_dir()
    created = [p for p in [target.parent, *target.parent.parents] if not p.exists()]
    try:
        if existing:
            for stale in target.glob(".calibgraph-*"):  # a run killed outright (SIGKILL) left these
                shutil.rmtree(stale, ignore_errors=True)
            tmp = Path(tempfile.mkdtemp(prefix=".calibgraph-partial-", dir=target))
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))
    except OSError as exc:
        raise CalibgraphError(f"--out {target}: cannot write there ({exc.strerror})") from None
    try:
        yield tmp
        os.chmod(tmp, 0o755)
        if existing:
            _swap_into(target, tmp)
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


def _swap_into(target: Path, staged: Path) -> None:
    """Replace ``target``'s entries by ``staged``'s, renames within ``target`` only; an earlier
    result is put back if the move fails half-way."""
    old = Path(tempfile.mkdtemp(prefix=".calibgraph-old-", dir=target))
    previous = [p for p in target.iterdir() if p not in (staged, old)]
    moved: list[Path] = []
    try:
        for p in previous:
            os.rename(p, old / p.name)
        for p in staged.iterdir():
            os.rename(p, target / p.name)
            moved.append(target / p.name)
    except BaseException as exc:  # an OSError, or Ctrl-C / SIGTERM between two renames: put it back
        for p in moved:
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
        for p in old.iterdir():
            os.rename(p, target / p.name)
        shutil.rmtree(old, ignore_errors=True)
        if isinstance(exc, OSError):
            raise CalibgraphError(f"--out {target}: the result could not be moved in ({exc.strerror}); the earlier "
                                  "one is kept") from None
        raise
    shutil.rmtree(old, ignore_errors=True)
    staged.rmdir()


def terminate_as_interrupt() -> None:
    """Handle SIGTERM (a scheduler or CI stopping the run) as Ctrl-C: the same clean-up runs."""
    import signal

    def handler(signum, frame):  # noqa: ARG001
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (an embedding application): leave its handlers alone
        pass


class _Dumper(yaml.SafeDumper):
    pass


def _represent_list(dumper: yaml.SafeDumper, data: list):
    # Short numeric lists (vectors, matrix rows) in flow style: [1.0, 2.0, 3.0].
    flow = len(data) <= 9 and all(isinstance(v, (int, float)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def dump_yaml(data: dict) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=120)
