"""A run's resumable checkpoint small enough to commit: ``latest.pt`` without the collection's position.

    python scripts/portable_checkpoint.py runs/nominal_building_ft_s0 checkpoints/training/nominal_building_ft_s0

A training run that outlasts one machine (a 180-minute session, a Slurm time limit) is continued elsewhere
from its ``checkpoints/latest.pt``. That file holds the networks, the optimizer, the counters, the RNG
streams, the outcome window and the collector's state: every environment's world and the carried
tensordict (33 MB of the 36 MB of a 64-env DUGM run). This script writes a copy without the collector's
state (about 3 MB), plus the run's ``config.yaml``, ``metrics.jsonl`` and ``curve.png``, into ``DST``.
Resuming from it (copy ``DST`` to a run directory, then ``dugmr stage=nominal resume=<that directory>``)
continues the frame count, the learning-rate schedule, the optimizer and the RNG streams exactly; only the
episodes in progress at the checkpoint are dropped and new ones start (as a multi-process collector's
resume always does). The copy is written atomically; the source run is not touched.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from dugmr.artifacts import atomic_save, read_checkpoint  # noqa: E402
from dugmr.errors import MissingFileError  # noqa: E402

FILES = ("config.yaml", "metrics.jsonl", "curve.png")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, help="a training run directory (with checkpoints/latest.pt)")
    ap.add_argument("dst", type=Path, help="where the portable copy goes (created)")
    args = ap.parse_args(argv)
    src = args.run_dir / "checkpoints" / "latest.pt"
    if not src.is_file():
        raise MissingFileError(f"run_dir={args.run_dir}: no checkpoints/latest.pt (not a training run directory)")
    ckpt = read_checkpoint(src)
    for key in ("frames", "updates", "actor", "optim"):
        if key not in ckpt:
            raise ValueError(f"{src}: not a PPO stage checkpoint (no '{key}')")
    ckpt["collector"] = None  # the one thing a portable resume gives up: the episodes in progress
    (args.dst / "checkpoints").mkdir(parents=True, exist_ok=True)
    out = atomic_save(ckpt, args.dst / "checkpoints" / "latest.pt")
    for name in FILES:
        if (args.run_dir / name).is_file():
            shutil.copy2(args.run_dir / name, args.dst / name)
    print(f"{out}: {out.stat().st_size / 1e6:.1f} MB, {ckpt['frames']:,} frames, {ckpt['updates']} updates")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
