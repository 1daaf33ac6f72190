"""A run directory's ownership: one process at a time (an advisory lock), what it already holds, moving an old
run aside on ``+overwrite=true``, and the stale temporary files a killed process left (docs/cli.md).

    lock_run_dir     ``fcntl.flock`` on ``<run_dir>/.lock`` for the stage's lifetime; the file records the pid,
                     host and command, and a second process is refused with them
    release_run_dir  drop this process's lock (the stage's end; a process that dies drops it too)
    holds_run        whether a directory already holds a run (config, checkpoints, metrics, a final artifact)
    move_aside       ``R`` -> ``R.old-<UTC time>`` (``+overwrite=true``), keeping the lock in ``R``
    clean_stale_tmp  delete the ``*.tmp`` files of an interrupted atomic write
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import sys
import time
from pathlib import Path
from typing import Any

LOCK_NAME = ".lock"

#: what marks a directory as holding a run (the nominal stage's files; another stage's final artifact is
#: passed to :func:`holds_run`)
RUN_MARKERS = ("config.yaml", "checkpoints", "metrics.jsonl")


class RunDirLocked(RuntimeError):
    """Another process holds the run directory."""


class RunExists(RuntimeError):
    """A fresh start into a directory that already holds a run."""


# this process's locks: run directory -> [open lock file, depth]; re-entrant so a pipeline's stages (one
# process) can pass the same directory along
_HELD: dict[Path, list[Any]] = {}


def lock_run_dir(run_dir: str | Path) -> Path:
    """Take the advisory lock of ``run_dir`` (created if absent) or raise :class:`RunDirLocked` naming the
    process that holds it. Re-entrant within one process; released by :func:`release_run_dir` or exit."""
    run_dir = Path(run_dir).resolve()
    if run_dir in _HELD:
        _HELD[run_dir][1] += 1
        return run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / LOCK_NAME
    f = open(path, "a+")  # noqa: SIM115 - held open for the stage's lifetime
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        try:
            who = json.loads(f.read() or "{}")
        except json.JSONDecodeError:
            who = {}
        f.close()
        raise RunDirLocked(
            f"run directory {run_dir} is in use by pid {who.get('pid', '?')} on {who.get('host', '?')} "
            f"(command: {who.get('command', '?')}, since {who.get('since', '?')}); wait for it to end or use "
            "another run_dir"
        ) from None
    f.seek(0)
    f.truncate()
    f.write(
        json.dumps(
            {
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "command": " ".join(sys.argv),
                "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            }
        )
    )
    f.flush()
    _HELD[run_dir] = [f, 1]
    return run_dir


def release_run_dir(run_dir: str | Path) -> None:
    """Drop one level of this process's lock on ``run_dir`` (nothing if it holds none)."""
    run_dir = Path(run_dir).resolve()
    held = _HELD.get(run_dir)
    if held is None:
        return
    held[1] -= 1
    if held[1] <= 0:
        f = held[0]
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        f.close()
        del _HELD[run_dir]


def holds_run(run_dir: str | Path, final: str | None = None) -> list[str]:
    """The names in ``run_dir`` that mark a run (:data:`RUN_MARKERS`, and ``final`` when given); [] if none."""
    run_dir = Path(run_dir)
    return [n for n in (*RUN_MARKERS, *([final] if final else [])) if (run_dir / n).exists()]


def move_aside(run_dir: str | Path) -> Path:
    """Move everything in ``run_dir`` except its lock into ``<run_dir>.old-<UTC time>``; that directory."""
    run_dir = Path(run_dir)
    dest = run_dir.with_name(f"{run_dir.name}.old-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}")
    n = 1
    while dest.exists():
        dest = dest.with_name(f"{dest.name.split('~')[0]}~{n}")
        n += 1
    dest.mkdir(parents=True)
    for p in run_dir.iterdir():
        if p.name != LOCK_NAME:
            shutil.move(str(p), dest / p.name)
    return dest


def clean_stale_tmp(run_dir: str | Path, depth: int = 2) -> list[Path]:
    """Delete the temporary files an interrupted atomic write left (``.<name>.<pid>.tmp`` of ``atomic_save``,
    ``*.tmp`` of the loggers, ``.<name>.tmp.png`` of the figures) in ``run_dir`` and ``depth - 1`` levels of
    subdirectories; the deleted paths. Call only while holding the lock (no writer is running)."""
    out: list[Path] = []

    def visit(d: Path, level: int) -> None:
        for p in d.iterdir():
            if p.is_file() and (p.name.endswith(".tmp") or (p.name.startswith(".") and ".tmp." in p.name)):
                p.unlink()
                out.append(p)
            elif p.is_dir() and level > 1 and not p.name.startswith(".tmp-"):
                visit(p, level - 1)

    if Path(run_dir).is_dir():
        visit(Path(run_dir), depth)
    return out
