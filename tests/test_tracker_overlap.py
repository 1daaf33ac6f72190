"""The overlapped tracker (dugmr.perception.overlap): the helper thread tracks scan rows while the simulator
casts the next ones; the results must be the serial tracker's, bit for bit, and a failed step must neither
hang nor corrupt the next one."""

from __future__ import annotations

import pickle
import threading

import numpy as np
import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.transforms import Transform

from dugmr import make_env
from dugmr.perception import Tracker, TrackerCore, kernels, overlap
from dugmr.perception.bench import _Actions
from dugmr.perception.config import ConfigError, tracker_config
from dugmr.sim import kernels as sim_kernels

# Short episodes, so that the rollouts below cross resets (partial and full).
_WORLD = {"max_steps": 25}


def _usable() -> str | None:
    return overlap.usable(TrackerCore(), 8)


needs_overlap = pytest.mark.skipif(_usable() is not None, reason=f"overlap unavailable here: {_usable()}")


def _rollout(tracker_cfg: dict, steps: int, num_envs: int = 8, seed: int = 3, serial_from: int = -1):
    env = TransformedEnv(make_env(num_envs, seed=seed, config=_WORLD), Tracker(tracker_cfg))
    act = _Actions(env, seed)
    td = env.reset()
    outs = []
    for t in range(steps):
        if t == serial_from:  # as the contention back-off does: ten steps through the serial tracker
            env.transform._overlap._backoff_left = 10
        td, nxt = env.step_and_maybe_reset(act(td))
        outs.append(td["next", "tracks"].clone())
        td = nxt
    return env, outs


@needs_overlap
def test_overlapped_tracker_equals_the_serial_tracker_bit_for_bit():
    env_on, on = _rollout({}, steps=80, serial_from=40)
    env_off, off = _rollout({"overlap": False}, steps=80)
    assert env_on.transform.overlap_status.startswith("on"), env_on.transform.overlap_status
    assert env_off.transform.overlap_status.startswith("off")
    assert sum(int(t["valid"].sum()) for t in on) > 0  # pedestrians were tracked at all
    for t, (a, b) in enumerate(zip(on, off, strict=True)):
        for k in a.keys():
            assert torch.equal(a[k], b[k]), (t, k)
    s_on, s_off = env_on.transform.core.state, env_off.transform.core.state
    for k, v in s_on.tensors().items():
        assert torch.equal(v, getattr(s_off, k)), k
    ov = env_on.transform._overlap
    assert ov.steps == 70 and ov.serial_steps == 10 and ov.helper_envs > 0  # the helper did take environments
    # last_clusters reads the overlap's buffers: the same clusters as the serial tracker's last step
    ca, cb = env_on.transform.core.last_clusters, env_off.transform.core.last_clusters
    for k in ca:
        assert torch.equal(ca[k], cb[k]), k


@needs_overlap
def test_scan_publish_equals_raycast_then_noise():
    env = make_env(5, seed=1)
    env.reset()
    s, lid = env.world_state(), env.cfg.lidar
    circles = torch.cat([s["circles"], torch.cat([s["ped_pos"], s["ped_radius"][..., None]], -1)], 1)
    mask = torch.cat([s["circ_mask"], s["ped_mask"]], 1)
    noise, uniform = torch.randn(5, lid.num_beams), torch.rand(5, lid.num_beams)
    pose = s["pose"]
    ref = sim_kernels.raycast(pose[:, :2], pose[:, 2], lid.num_beams, s["segments"], s["seg_mask"], circles,
                              mask, lid.range_max)
    ref = sim_kernels.scan_noise(ref, noise, uniform, s["noise_std"], s["dropout"], lid.range_min, lid.range_max)
    out = np.full((5, lid.num_beams), np.nan, dtype=np.float32)
    progress = np.zeros(16, dtype=np.int64)
    sim_kernels.scan_publish(pose[:, :2], pose[:, 2], s["segments"], s["seg_mask"], circles, mask, lid.range_max,
                             noise, uniform, s["noise_std"], s["dropout"], lid.range_min, out, progress, 8)
    assert torch.equal(torch.from_numpy(out), ref)
    assert progress[8] == 5 and not progress[:8].any() and not progress[9:].any()


@needs_overlap
def test_a_step_that_fails_while_casting_cancels_and_the_next_step_works(monkeypatch):
    env = TransformedEnv(make_env(6, seed=0), Tracker())
    td = env.reset()
    assert env.transform._overlap is not None
    act = _Actions(env, 0)
    td, td_next = env.step_and_maybe_reset(act(td))

    def broken(*args, **kwargs):
        raise RuntimeError("ray caster failed")

    monkeypatch.setattr(sim_kernels, "scan_publish", broken)
    with pytest.raises(RuntimeError, match="ray caster failed"):
        env.step(act(td_next.clone()))  # the helper is waiting for row 0: it must give up, not hang
    monkeypatch.undo()
    ov = env.transform._overlap
    assert ov._thread.is_alive() and not ov._open
    td, _ = env.step_and_maybe_reset(act(td_next))
    assert td["next", "tracks", "mean"].shape == (6, 16, 4)
    assert int(ov.ctl[kernels._DONE]) == 6  # the step after the failure tracked all six


@needs_overlap
def test_no_overlap_when_a_transform_before_the_tracker_rewrites_the_scan():
    class ClipScan(Transform):
        def __init__(self):
            super().__init__(in_keys=["scan"], out_keys=["scan"])

        def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
            return obs.clamp_max(5.0)

        def _reset(self, tensordict, tensordict_reset):
            return self._call(tensordict_reset)

    env = TransformedEnv(make_env(4, seed=0), Compose(ClipScan(), Tracker()))
    env.reset()
    tracker = env.transform[1]
    assert tracker.overlap_status.startswith("off") and "ClipScan" in tracker.overlap_status
    assert tracker._overlap is None


def test_overlap_config_is_validated():
    assert tracker_config({}).overlap is True
    with pytest.raises(ConfigError, match="overlap"):
        tracker_config({"overlap": "yes"})


@needs_overlap
def test_helper_thread_stops_on_close_and_copies_carry_no_thread():
    core = TrackerCore()
    ov = overlap.TrackerOverlap(core, 4)
    assert ov._thread.is_alive()
    assert pickle.loads(pickle.dumps(ov)) is None  # a copy sent to a worker process has no helper
    ov.close()
    assert not ov._thread.is_alive()
    ov.close()  # idempotent


@needs_overlap
def test_a_new_tracker_state_restarts_the_helper_on_it():
    core = TrackerCore()
    ov = overlap.TrackerOverlap(core, 4)
    try:
        old = ov._thread
        core.state = core._empty(4)  # e.g. a user restoring a state: the bound arrays are stale
        assert ov.begin()
        assert ov._thread is not old and ov._thread.is_alive() and not old.is_alive()
        ov.end(None)  # a step that never cast: its rows are cancelled, nothing hangs
        assert int(ov.ctl[kernels._DONE]) == 4
    finally:
        ov.close()


@needs_overlap
def test_atomic_add_loses_no_increment_across_threads():
    from numba import njit

    from dugmr._atomics import atomic_add, atomic_load

    @njit(nogil=True)
    def count(ctl, n):
        for _ in range(n):
            atomic_add(ctl, 8, 1)
        return atomic_load(ctl, 8)

    ctl = np.zeros(16, dtype=np.int64)
    count(ctl, 1)
    ctl[:] = 0
    threads = [threading.Thread(target=count, args=(ctl, 300_000)) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert ctl[8] == 600_000 and not ctl[:8].any()


@needs_overlap
def test_contention_backs_off_to_the_serial_tracker_and_comes_back():
    ov = overlap.TrackerOverlap(TrackerCore(), 4)
    try:
        for _ in range(3):
            ov._contention(1e-6)  # prompt joins: nothing happens
        assert ov._backoff_left == 0 and ov.backoffs == 0
        ov._contention(5e-3)
        ov._contention(1e-6)
        ov._contention(5e-3)
        assert ov.backoffs == 0  # isolated late joins (a hiccup of the machine) do not count
        for _ in range(4):
            ov._contention(5e-3)  # the helper held four joins in a row up by 5 ms
        assert ov.backoffs == 1 and ov._backoff_left == overlap._BACKOFF_MIN
        assert ov._backoff == 2 * overlap._BACKOFF_MIN  # the next back-off, if contention persists, is longer
        ov.core.reset(None, batch=4)
        assert not ov.begin() and ov.serial_steps == 1  # serial while backing off
        for _ in range(60):
            ov._contention(1e-6)  # a clean spell: the back-off length starts again from the minimum
        assert ov._backoff == overlap._BACKOFF_MIN
    finally:
        ov.close()

