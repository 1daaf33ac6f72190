"""Cost of the tracker inside the env loop: ``TransformedEnv(make_env(B), Tracker())`` against the bare env.

Random actions and ``step_and_maybe_reset`` (what TorchRL collectors call), as in
:mod:`dugmr.benchmarking.env_speed`. The two envs are timed in alternating blocks so that load from other
processes on a shared machine falls on both alike; the overhead is the median over blocks of the paired
difference in milliseconds per batched step.

    from dugmr.perception.bench import measure_tracker_overhead
    print(measure_tracker_overhead(num_envs=64))
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Mapping
from typing import Any

import torch


def _time_block(env: Any, td: Any, steps: int) -> tuple[float, float, Any]:
    """Wall-clock and process-CPU milliseconds per batched step over ``steps`` steps."""
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        td = env.rand_action(td)
        _, td = env.step_and_maybe_reset(td)
    return 1000 * (time.perf_counter() - t0) / steps, 1000 * (time.process_time() - c0) / steps, td


def measure_tracker_overhead(
    num_envs: int = 64,
    steps: int = 200,
    warmup: int = 30,
    repeats: int = 5,
    seed: int = 0,
    torch_threads: int = 1,
    world: str = "bench",
    tracker: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Milliseconds per batched step with and without the tracker (medians over ``repeats`` blocks).

    Args:
        num_envs: B.
        steps: batched steps per timed block.
        warmup: untimed steps first (numba compilation, caches).
        repeats: alternating blocks per env.
        seed: env seed (both envs get the same worlds).
        torch_threads: torch intra-op threads. Set again after the first reset: numba's OpenMP threading
            layer shares libgomp with torch and resets its thread count at the first parallel kernel.
        world: ``"bench"`` (the env benchmark's scene, see ``env_speed.BENCH_WORLD``) or ``"default"``.
        tracker: :class:`~dugmr.perception.config.TrackerConfig` fields.

    Returns:
        ``ms_bare``, ``ms_tracked`` (medians of wall-clock ms per step), ``overhead_ms`` (median paired
        difference), the same in process CPU time (``cpu_*``), the per-block lists, and the settings.
    """
    torch.set_num_threads(torch_threads)
    from torchrl.envs import TransformedEnv

    from dugmr import make_env
    from dugmr.benchmarking.env_speed import BENCH_WORLD
    from dugmr.perception.transform import Tracker

    overrides: dict[str, Any] = dict(BENCH_WORLD) if world == "bench" else {}
    bare = make_env(num_envs=num_envs, seed=seed, config=overrides)
    tracked = TransformedEnv(make_env(num_envs=num_envs, seed=seed, config=overrides), Tracker(tracker))
    td_b, td_t = bare.reset(), tracked.reset()
    torch.set_num_threads(torch_threads)
    *_, td_b = _time_block(bare, td_b, warmup)
    *_, td_t = _time_block(tracked, td_t, warmup)
    ms_b: list[float] = []
    ms_t: list[float] = []
    cpu_b: list[float] = []
    cpu_t: list[float] = []
    for _ in range(repeats):
        a, ca, td_b = _time_block(bare, td_b, steps)
        c, cc, td_t = _time_block(tracked, td_t, steps)
        ms_b.append(a)
        ms_t.append(c)
        cpu_b.append(ca)
        cpu_t.append(cc)
    diffs = [t - b for t, b in zip(ms_t, ms_b, strict=True)]
    cpu_diffs = [t - b for t, b in zip(cpu_t, cpu_b, strict=True)]
    return {
        "num_envs": num_envs,
        "steps_per_block": steps,
        "repeats": repeats,
        "torch_threads": torch.get_num_threads(),
        "world": world,
        "ms_bare": statistics.median(ms_b),
        "ms_tracked": statistics.median(ms_t),
        "overhead_ms": statistics.median(diffs),
        # Process CPU time: on a shared machine it leaves out the time the process waits for a core.
        "cpu_ms_bare": statistics.median(cpu_b),
        "cpu_ms_tracked": statistics.median(cpu_t),
        "cpu_overhead_ms": statistics.median(cpu_diffs),
        "blocks_bare": ms_b,
        "blocks_tracked": ms_t,
    }


def table(row: Mapping[str, Any]) -> str:
    """One Markdown row for ``scripts/bench_env.py``'s tracker column."""
    return (
        "| B | bare ms / step | with Tracker ms / step | tracker overhead ms / step | overhead, CPU time |\n"
        "| ---: | ---: | ---: | ---: | ---: |\n"
        f"| {row['num_envs']} | {row['ms_bare']:.2f} | {row['ms_tracked']:.2f} | {row['overhead_ms']:.3f} | "
        f"{row['cpu_overhead_ms']:.3f} |"
    )
