"""Metric loggers of the stages, chosen by ``logger=<name>`` (``conf/logger/``) through ``_target_``.

Every logger keeps the run directory's own record: ``metrics.jsonl`` (one JSON object per call) and
``metrics.csv`` (one row per call, a column per metric). ``WandbLogger`` and ``TensorboardLogger`` add their
backend on top. wandb runs offline unless its config says ``mode: online``; nothing else reaches the network.

A logger is a plain object with ``log(metrics, step)`` and ``close()``; ``truncate(step)`` drops rows after
``step`` when a run resumes from a checkpoint, so the record has no duplicated updates.
"""

from __future__ import annotations

import csv
import json
import math
import os
import secrets
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def _plain(value: Any) -> Any:
    """A JSON/CSV scalar from a float, int, bool or 0-d tensor."""
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class CSVLogger:
    """Writes ``metrics.jsonl`` and ``metrics.csv`` in ``run_dir`` (appends across resumes).

    Args:
        run_dir: the stage's run directory.
        config: the resolved config (unused here; the stage writes ``config.yaml`` itself).
        flush_every: rewrite the CSV after this many calls (the JSONL line is written at once).
    """

    def __init__(self, run_dir: str | Path, config: Mapping[str, Any] | None = None, flush_every: int = 1, **_: Any):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.jsonl = self.run_dir / "metrics.jsonl"
        self.csv = self.run_dir / "metrics.csv"
        self.flush_every = max(1, int(flush_every))
        self.rows: list[dict[str, Any]] = self._read()
        self._pending = 0

    def _read(self) -> list[dict[str, Any]]:
        if not self.jsonl.is_file():
            return []
        rows = []
        for line in self.jsonl.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut by a kill: drop it
                continue
        return rows

    def truncate(self, step: int) -> None:
        """Keep only the rows with ``step <= step`` (called on resume from the checkpoint's update count)."""
        self.rows = [r for r in self.rows if int(r.get("step", 0)) <= step]
        tmp = self.jsonl.with_suffix(".jsonl.tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in self.rows))
        os.replace(tmp, self.jsonl)
        self._write_csv()

    def log(self, metrics: Mapping[str, Any], step: int) -> None:
        row = {"step": int(step), **{k: _plain(v) for k, v in metrics.items()}}
        self.rows.append(row)
        with self.jsonl.open("a") as f:
            f.write(json.dumps(row) + "\n")
        self._pending += 1
        if self._pending >= self.flush_every:
            self._write_csv()

    def _write_csv(self) -> None:
        columns: dict[str, None] = {}
        for r in self.rows:
            columns.update(dict.fromkeys(r))
        tmp = self.csv.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(columns))
            w.writeheader()
            w.writerows(self.rows)
        os.replace(tmp, self.csv)
        self._pending = 0

    def close(self) -> None:
        self._write_csv()


class WandbLogger(CSVLogger):
    """CSV/JSONL plus Weights & Biases, **offline by default** (``mode: offline``; ``online`` only on request).

    The wandb run id is stored in the run directory, so a resumed run continues the same wandb run.
    ``WANDB_MODE`` in the environment (e.g. ``disabled`` in the tests) takes precedence, as wandb documents.
    """

    def __init__(
        self,
        run_dir: str | Path,
        config: Mapping[str, Any] | None = None,
        project: str = "dugmr",
        entity: str | None = None,
        mode: str = "offline",
        run_name: str | None = None,
        group: str | None = None,
        tags: list[str] | None = None,
        flush_every: int = 1,
        **_: Any,
    ) -> None:
        super().__init__(run_dir, config, flush_every)
        import wandb  # heavy: loaded only for logger=wandb

        if mode not in ("offline", "online", "disabled"):
            raise ValueError(f"logger.mode={mode!r}; expected offline, online or disabled")
        id_file = self.run_dir / "wandb_id.txt"
        run_id = id_file.read_text().strip() if id_file.is_file() else secrets.token_hex(4)
        id_file.write_text(run_id)
        self.run = wandb.init(
            project=project,
            entity=entity,
            mode=os.environ.get("WANDB_MODE", mode),  # type: ignore[arg-type]
            dir=str(self.run_dir),
            name=run_name or self.run_dir.name,
            group=group,
            tags=list(tags or []),
            id=run_id,
            resume="allow",
            config=dict(config or {}),
        )

    def log(self, metrics: Mapping[str, Any], step: int) -> None:
        super().log(metrics, step)
        self.run.log({k: _plain(v) for k, v in metrics.items()}, step=int(step))

    def close(self) -> None:
        super().close()
        self.run.finish()


class TensorboardLogger(CSVLogger):
    """CSV/JSONL plus TensorBoard event files in ``run_dir/tensorboard`` (needs ``pip install dugmr[tensorboard]``)."""

    def __init__(
        self,
        run_dir: str | Path,
        config: Mapping[str, Any] | None = None,
        subdir: str = "tensorboard",
        flush_every: int = 1,
        **_: Any,
    ) -> None:
        super().__init__(run_dir, config, flush_every)
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as e:  # torch's writer needs the tensorboard package
            raise ImportError(
                "logger=tensorboard needs the tensorboard package: pip install 'dugmr[tensorboard]'"
            ) from e
        self.writer = SummaryWriter(log_dir=str(self.run_dir / subdir))

    def log(self, metrics: Mapping[str, Any], step: int) -> None:
        super().log(metrics, step)
        for k, v in metrics.items():
            v = _plain(v)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                self.writer.add_scalar(k, v, global_step=int(step))

    def close(self) -> None:
        super().close()
        self.writer.close()


def make_logger(cfg: Mapping[str, Any] | None, run_dir: str | Path, config: Mapping[str, Any] | None = None) -> Any:
    """The logger class named by ``cfg._target_`` (``CSVLogger`` when the node has none), built with its fields.

    The class is called directly rather than through ``hydra.utils.instantiate``: ``config`` (the whole
    run config, with the stage's own ``_target_``) is data for the logger, not something to instantiate.
    """
    from hydra.utils import get_class

    if hasattr(cfg, "_metadata"):
        from omegaconf import OmegaConf

        cfg = OmegaConf.to_container(cfg, resolve=True)  # type: ignore[assignment]
    node = dict(cfg or {})
    node.pop("name", None)
    cls = get_class(node.pop("_target_")) if "_target_" in node else CSVLogger
    return cls(run_dir, config, **node)
