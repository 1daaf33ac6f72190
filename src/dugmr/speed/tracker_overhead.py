"""Cost of the tracker inside the env loop: ``TransformedEnv(make_env(B), Tracker())`` against the bare env.

Random actions and ``step_and_maybe_reset`` (what TorchRL collectors call), as in
:mod:`dugmr.speed.env_speed`. Every env gets the same seed and the same action sequence (one seeded
generator each), so all run identical episodes and block ``i`` of one does exactly the simulator work of
block ``i`` of the others: a difference is the tracker alone, not a different number of resets. The envs are
timed in alternating blocks so that load from other processes on a shared machine falls on all alike; an
overhead is the median over blocks of the paired difference in milliseconds per batched step.

The same blocks time the tracker twice: serially (``overlap=False``, the default: all of it on the main
thread, after the ray casting) and with the optional overlap (``overlap=True``, see
:mod:`dugmr.perception.overlap`: where it can, the tracker works on a helper thread while the simulator
ray-casts), so ``overlap_saves_ms`` and ``overlap_pays`` say whether turning the overlap on pays on the machine
at hand, under its present load. An ``outputs only`` transform writes the tracker's eight output tensors
without computing them: the part of the overhead that is TorchRL and TensorDict handling a transform and its
outputs, which no kernel speed removes. The time spent inside :meth:`TrackerCore.step` by the serial tracker
is also clocked directly.

    from dugmr.speed.tracker_overhead import measure_tracker_overhead
    print(measure_tracker_overhead(num_envs=64))
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import TransformedEnv

from dugmr.envs import make_env
from dugmr.perception.transform import Tracker, TrackerCore
from dugmr.speed.env_speed import BENCH_WORLD


class _Actions:
    """Uniform random actions within the env's action bounds from a generator of its own (reproducible)."""

    def __init__(self, env: Any, seed: int):
        spec = env.action_spec
        self.low, self.span = spec.space.low, spec.space.high - spec.space.low
        self.key = env.action_key
        self.gen = torch.Generator().manual_seed(seed)

    def __call__(self, td: Any) -> Any:
        td.set(self.key, self.low + self.span * torch.rand(self.low.shape, generator=self.gen))
        return td


def _time_block(env: Any, td: Any, steps: int, actions: _Actions) -> tuple[float, float, Any]:
    """Wall-clock and process-CPU milliseconds per batched step over ``steps`` steps; ``actions(td)`` writes
    each step's action."""
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        td = actions(td)
        _, td = env.step_and_maybe_reset(td)
    return 1000 * (time.perf_counter() - t0) / steps, 1000 * (time.process_time() - c0) / steps, td


class _OutputsOnly(Tracker):
    """The tracker's key schema and handling, with freshly allocated zero outputs instead of tracking."""

    _template: dict[str, torch.Tensor] | None = None

    def _empty(self) -> dict[str, torch.Tensor]:
        if self._template is None:  # the schema the tracker declares (``parent`` is the env before it)
            spec = self.transform_observation_spec(self.parent.full_observation_spec.clone())
            self._template = dict(spec[self.out_key].zero().items())
        return {k: torch.zeros_like(v) for k, v in self._template.items()}

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict, self._empty())

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._write(tensordict_reset, self._empty())


def _clock(core: TrackerCore) -> list[float]:
    """Wrap this ``core``'s ``step`` so that it adds its seconds to the returned one-element list."""
    spent = [0.0]
    step = core.step

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return step(*args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - t0

    core.step = timed  # type: ignore[method-assign]
    return spent


def measure_tracker_overhead(
    num_envs: int = 64,
    steps: int = 100,
    warmup: int = 30,
    repeats: int = 15,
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
        seed: env seed and action seed (all envs get the same worlds and actions).
        torch_threads: torch intra-op threads. Set again after the first reset: numba's OpenMP threading
            layer shares libgomp with torch and resets its thread count at the first parallel kernel.
        world: ``"bench"`` (the env benchmark's scene, see ``env_speed.BENCH_WORLD``) or ``"default"``.
        tracker: :class:`~dugmr.perception.config.TrackerConfig` fields.

    Returns:
        ``ms_bare``, ``ms_tracked`` (medians of wall-clock ms per step; tracked: as ``tracker`` configures
        it, serial by default), ``overhead_ms`` (its median paired difference to the bare env),
        ``serial_overhead_ms`` and ``overlap_overhead_ms`` (the same with ``overlap=False`` and ``True``),
        ``overlap_saves_ms`` (median paired difference serial minus overlap: positive where the overlap is
        faster), ``overlap_pays`` (faster in at least 3 of 4 blocks and by the median, with the overlap
        actually on), ``outputs_only_ms`` (the overhead of writing the outputs without tracking), ``core_ms``
        (time inside the serial tracker's ``TrackerCore.step`` per batched step, resets included),
        ``cpu_overhead_ms`` and ``overlap_cpu_overhead_ms`` (the paired differences in process CPU time, both
        threads, which leave out waits for a core), ``overlap`` (the overlapped tracker's
        ``overlap_status``), ``helper_share`` (the fraction of environment steps its helper thread tracked),
        ``serial_share`` (the fraction of steps its contention back-off left to the serial tracker), the
        per-block lists, and the settings.
    """
    torch.set_num_threads(torch_threads)
    overrides: dict[str, Any] = dict(BENCH_WORLD) if world == "bench" else {}

    def env_with(transform: Any = None) -> Any:
        env = make_env(num_envs=num_envs, seed=seed, config=overrides)
        return env if transform is None else TransformedEnv(env, transform)

    configured = Tracker(tracker).cfg.overlap  # the run's own setting: its overhead is ``overhead_ms``
    envs = {
        "bare": env_with(),
        "serial": env_with(Tracker({**dict(tracker or {}), "overlap": False})),
        "overlap": env_with(Tracker({**dict(tracker or {}), "overlap": True})),
        "outputs_only": env_with(_OutputsOnly(tracker)),
    }
    tds = {k: e.reset() for k, e in envs.items()}
    acts = {k: _Actions(e, seed) for k, e in envs.items()}  # the same actions: the same episodes
    torch.set_num_threads(torch_threads)
    wall: dict[str, list[float]] = {k: [] for k in envs}
    cpu: dict[str, list[float]] = {k: [] for k in envs}
    core_seconds = _clock(envs["serial"].transform.core)
    for rep in range(repeats + 1):
        for k, env in envs.items():
            ms, cms, tds[k] = _time_block(env, tds[k], warmup if rep == 0 else steps, acts[k])
            if rep == 0:  # warm-up: not timed, and not clocked
                core_seconds[0] = 0.0
            else:
                wall[k].append(ms)
                cpu[k].append(cms)

    def paired(k: str, times: dict[str, list[float]], base: str = "bare") -> float:
        return statistics.median([t - b for t, b in zip(times[k], times[base], strict=True)])

    saves = [s - o for s, o in zip(wall["serial"], wall["overlap"], strict=True)]
    tracked = "overlap" if configured else "serial"
    with_overlap = envs["overlap"].transform
    ov = with_overlap.step_hook
    return {
        "num_envs": num_envs,
        "steps_per_block": steps,
        "repeats": repeats,
        "torch_threads": torch.get_num_threads(),
        "world": world,
        "ms_bare": statistics.median(wall["bare"]),
        "ms_tracked": statistics.median(wall[tracked]),
        "overhead_ms": paired(tracked, wall),
        "serial_overhead_ms": paired("serial", wall),
        "overlap_overhead_ms": paired("overlap", wall),
        "overlap_saves_ms": statistics.median(saves),
        # Conservative: faster in at least three blocks out of four, and by the median too.
        "overlap_pays": bool(ov is not None and statistics.median(saves) > 0
                             and sum(d > 0 for d in saves) >= 0.75 * len(saves)),
        "outputs_only_ms": paired("outputs_only", wall),
        "core_ms": 1000 * core_seconds[0] / (repeats * steps),
        "cpu_overhead_ms": paired(tracked, cpu),
        "overlap_cpu_overhead_ms": paired("overlap", cpu),
        "overlap": with_overlap.overlap_status,
        "helper_share": (ov.helper_envs / max((ov.steps + ov.serial_steps) * num_envs, 1)) if ov is not None else 0.0,
        "serial_share": (ov.serial_steps / max(ov.steps + ov.serial_steps, 1)) if ov is not None else 1.0,
        "blocks_bare": wall["bare"],
        "blocks_tracked": wall[tracked],
        "blocks_serial": wall["serial"],
        "blocks_overlap": wall["overlap"],
    }


def table(row: Mapping[str, Any]) -> str:
    """Markdown rows for ``scripts/bench_env.py``'s tracker column, and whether the overlap pays here."""
    verdict = "pays here: consider perception.overlap=true" if row["overlap_pays"] else (
        "does not pay here: keep the default perception.overlap=false")
    return (
        "| B | bare ms / step | with Tracker ms / step | serial tracker overhead ms / step | overhead with "
        "overlap=True | outputs-only transform | in TrackerCore.step (serial) | overhead, CPU time "
        "(overlap, both threads) | helper thread's share |\n"
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
        f"| {row['num_envs']} | {row['ms_bare']:.2f} | {row['ms_tracked']:.2f} | {row['serial_overhead_ms']:.3f} | "
        f"{row['overlap_overhead_ms']:.3f} | {row['outputs_only_ms']:.3f} | {row['core_ms']:.3f} | "
        f"{row['overlap_cpu_overhead_ms']:.3f} | {100 * row['helper_share']:.0f} % |\n\n"
        f"overlap: {row['overlap']}; steps left serial by the contention back-off: {100 * row['serial_share']:.0f} %; "
        f"the overlap saves {row['overlap_saves_ms']:.3f} ms / step (median paired block): {verdict}"
    )


if __name__ == "__main__":  # python -m dugmr.speed.tracker_overhead [B ...]: does the overlap pay here?
    import sys

    for b in [int(a) for a in sys.argv[1:]] or [64]:
        print(table(measure_tracker_overhead(num_envs=b)))
