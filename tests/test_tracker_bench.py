"""The tracker-overhead benchmark (dugmr.speed.tracker_overhead) measures what it says: paired envs on identical
trajectories, and an outputs-only stand-in with the tracker's exact output schema."""

from __future__ import annotations

import numpy as np
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from dugmr import make_env
from dugmr.perception import Tracker, TrackerCore
from dugmr.speed.tracker_overhead import _Actions, _OutputsOnly, _time_block, measure_tracker_overhead, table

_ORIGINAL_STEP = TrackerCore.step


def test_seeded_actions_give_the_bare_and_the_tracked_env_the_same_episodes():
    bare = make_env(4, seed=5)
    tracked = TransformedEnv(make_env(4, seed=5), Tracker({"overlap": True}))
    tb, tt = bare.reset(), tracked.reset()
    *_, tb = _time_block(bare, tb, 40, _Actions(bare, 1))
    *_, tt = _time_block(tracked, tt, 40, _Actions(tracked, 1))
    # Bit for bit: the tracked env's overlapped step (where the overlap can run) casts through scan_publish, the
    # bare env through raycast then scan_noise, but both run the same per-environment functions.
    assert torch.equal(tb["odom"], tt["odom"]) and torch.equal(tb["scan"], tt["scan"])
    assert "tracks" in tt.keys() and "tracks" not in tb.keys()


def test_outputs_only_stand_in_has_the_tracker_schema():
    real = TransformedEnv(make_env(3, seed=0), Tracker())
    fake = TransformedEnv(make_env(3, seed=0), _OutputsOnly())
    check_env_specs(fake)
    a, b = real.rollout(3)["next", "tracks"], fake.rollout(3)["next", "tracks"]
    assert sorted(a.keys()) == sorted(b.keys())
    for k in a.keys():
        assert a[k].shape == b[k].shape and a[k].dtype == b[k].dtype, k
    assert not b["valid"].any()


def test_measure_tracker_overhead_reports_every_part():
    # The default tracker (overlap off) is the tracked one; the overlap is timed beside it either way.
    row = measure_tracker_overhead(num_envs=2, steps=3, warmup=2, repeats=2, world="default")
    for k in ("ms_bare", "ms_tracked", "overhead_ms", "serial_overhead_ms", "overlap_overhead_ms",
              "overlap_saves_ms", "outputs_only_ms", "core_ms", "cpu_overhead_ms", "overlap_cpu_overhead_ms",
              "helper_share", "serial_share"):
        assert isinstance(row[k], float), k
    assert row["blocks_tracked"] == row["blocks_serial"] and row["overhead_ms"] == row["serial_overhead_ms"]
    saves = sorted(s - o for s, o in zip(row["blocks_serial"], row["blocks_overlap"], strict=True))
    assert row["overlap_saves_ms"] == (saves[0] + saves[1]) / 2  # the median of two paired blocks
    assert isinstance(row["overlap_pays"], bool)
    if row["overlap"].startswith("off"):  # no overlap here (e.g. one CPU): it cannot pay
        assert not row["overlap_pays"] and row["helper_share"] == 0.0
    assert row["core_ms"] > 0  # the clock saw the serial tracker's steps
    assert TrackerCore.step is _ORIGINAL_STEP  # and let go of it
    assert len(row["blocks_bare"]) == 2
    assert "overlap saves" in table(row) and ("does not pay" in table(row)) != row["overlap_pays"]


def test_kernel_benchmark_records_and_replays_a_rollout():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_tracker_kernel.py"
    spec = importlib.util.spec_from_file_location("bench_tracker_kernel", path)
    assert spec is not None and spec.loader is not None
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    rec = script.record(num_envs=3, steps=6, seed=0)
    assert rec["scan"].shape == (7, 3, 360) and rec["odom"].shape == (7, 3, 5) and rec["done"].shape == (7, 3)
    again = script.record(num_envs=3, steps=6, seed=0)
    assert torch.equal(rec["scan"], again["scan"])  # seeded: both trees replay the same scans
    assert script.replay(rec, None) > 0 and script.replay(rec, np.zeros(16)) > 0
