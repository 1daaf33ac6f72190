"""Speed of the tracker alone (``TrackerCore.step``, kernel and its Python) on recorded scans, without TorchRL.

Records a rollout of the env benchmark's scene (``env_speed.BENCH_WORLD``: T corridors, 10 obstacles, 5
pedestrians) with seeded random actions, then replays its scans and poses through a fresh
:class:`~dugmr.perception.TrackerCore` (resetting the environments whose episode ended, as the transform
does) and prints milliseconds per batched step: with warm caches, and with the caches flushed between steps
by writing a buffer larger than L2 (inside the env loop the simulator's own work does that). Each figure is
the minimum over ``--repeats`` replays, the usual estimator for deterministic CPU-bound work on a shared
machine. The replay is deterministic, so two trees (e.g. before and after a kernel change) can be compared
on the same scans:

    python scripts/bench_tracker_kernel.py --batch 64 [--json runs/bench/tracker_kernel.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch


def record(num_envs: int, steps: int, seed: int) -> dict[str, torch.Tensor]:
    """Scans [T, B, R], odometry [T, B, 5] and done flags [T, B] of a rollout with seeded random actions."""
    from dugmr import make_env
    from dugmr.speed.env_speed import BENCH_WORLD
    from dugmr.speed.tracker_overhead import _Actions

    env = make_env(num_envs=num_envs, seed=seed, config=dict(BENCH_WORLD))
    act = _Actions(env, seed)
    td = env.reset()
    scans, odom, done = [td["scan"].clone()], [td["odom"].clone()], [torch.zeros(num_envs, dtype=torch.bool)]
    for _ in range(steps):
        td, nxt = env.step_and_maybe_reset(act(td))
        scans.append(td["next", "scan"].clone())
        odom.append(td["next", "odom"].clone())
        done.append(td["next", "done"].reshape(-1).clone())
        td = nxt
    return {"scan": torch.stack(scans), "odom": torch.stack(odom), "done": torch.stack(done)}


def replay(rec: dict[str, torch.Tensor], flush: np.ndarray | None) -> float:
    """Milliseconds per batched step of one replay (the first step, which allocates the state, excluded)."""
    from dugmr.perception import TrackerCore

    core = TrackerCore()
    scan, odom, done = rec["scan"], rec["odom"], rec["done"]
    core.step(scan[0], odom[0])
    total = 0.0
    for t in range(1, scan.shape[0]):
        if flush is not None:
            flush += 1.0  # evict the tracker's state, as the simulator's step does in the env loop
        t0 = time.perf_counter()
        core.step(scan[t], odom[t])
        if bool(done[t].any()):
            core.reset(done[t])
        total += time.perf_counter() - t0
    return 1000 * total / (scan.shape[0] - 1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--steps", type=int, default=200, help="recorded steps")
    p.add_argument("--repeats", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--flush-mb", type=float, default=8.0, help="buffer written between steps when flushing")
    p.add_argument("--json", type=str, default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    from dugmr.speed.env_speed import machine

    rec = record(args.batch, args.steps, args.seed)
    buf = np.zeros(int(args.flush_mb * 2**20) // 8)
    replay(rec, None)  # numba compilation or cache load
    warm, cold = [], []
    for _ in range(args.repeats):  # alternated, so that load from other processes falls on both
        warm.append(replay(rec, None))
        cold.append(replay(rec, buf))
    row = {
        "num_envs": args.batch, "steps": args.steps, "repeats": args.repeats, "warm_ms": min(warm),
        "flushed_ms": min(cold), "warm_median_ms": float(np.median(warm)), "flushed_median_ms": float(np.median(cold)),
    }
    print("| B | warm caches ms / step (min) | caches flushed ms / step (min) | medians |")
    print("| ---: | ---: | ---: | ---: |")
    print(f"| {args.batch} | {row['warm_ms']:.3f} | {row['flushed_ms']:.3f} | "
          f"{row['warm_median_ms']:.3f} / {row['flushed_median_ms']:.3f} |")
    info = machine()
    print(info)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"row": row, "machine": info}, indent=2))


if __name__ == "__main__":
    main()
