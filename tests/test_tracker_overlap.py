"""The optional overlapped tracker (dugmr.perception.overlap, off by default): the helper thread tracks scan
rows while the simulator casts the next ones; the results must be the serial tracker's, bit for bit, and a
failed step must neither hang nor corrupt the next one. The simulator and the Tracker see it through one hook
each (NavEnv.set_scan_hook: cast; Tracker.step_hook: collect), whose contracts are tested here too.

Bit for bit is the right bar here, on any CPU: the helper and the serial tracker run the same compiled
per-environment kernel (kernels._step_env) on independent environments, and numba compiles without
fast-math (no reassociation, no FMA contraction), so which thread ran an environment cannot change a bit.

Nothing here may depend on the machine's load (make test-busy): the back-off's contention signal
(TrackerOverlap.is_late) is pinned or scripted, the helper's share of the work is made certain by waiting for
it (_HelperTakesPart) rather than hoped for, and thread joins wait long enough for a loaded scheduler."""

from __future__ import annotations

import itertools
import pickle
import threading
import time

import numpy as np
import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.transforms import Transform

from dugmr import make_env
from dugmr.config import ConfigError
from dugmr.perception import Tracker, TrackerCore, overlap
from dugmr.perception.config import tracker_config
from dugmr.perception.overlap import cache
from dugmr.perception.overlap import kernels as ov_kernels
from dugmr.perception.overlap.helper import _BACKOFF_MIN
from dugmr.sim import kernels as sim_kernels
from dugmr.speed.tracker_overhead import _Actions

# Short episodes, so that the rollouts below cross resets (partial and full).
_WORLD = {"max_steps": 25}
_ON = {"overlap": True}
# A thread that was told to stop (or a helper that was posted a step) gets this long: far more than any
# scheduler delay, so that a loaded machine slows these tests down but does not fail them.
_PATIENCE_S = 60.0


def _never_late(waited: float) -> bool:
    """TrackerOverlap.is_late pinned: no join counts as late, so the back-off never engages by itself."""
    return False


def _failing_publish(out, progress, slot):
    raise RuntimeError("no scan this step")


def _usable() -> str | None:
    return overlap.usable(TrackerCore(_ON), 8)


needs_overlap = pytest.mark.skipif(_usable() is not None, reason=f"overlap unavailable here: {_usable()}")


class _HelperTakesPart:
    """Wraps ``sim_kernels.scan_publish``: on every ``every``-th published step, wait (after the ray casting,
    before the main thread claims what is left) until the helper thread has tracked an environment. Whether
    the helper is scheduled in time otherwise depends on the machine's load; this makes its share certain
    (``ov.helper_envs >= waits``) without changing what is computed."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, ov: overlap.TrackerOverlap, every: int = 2):
        self.ov, self.every, self.calls, self.waits = ov, every, 0, 0
        self._real = sim_kernels.scan_publish
        monkeypatch.setattr(sim_kernels, "scan_publish", self)

    def __call__(self, *args, **kwargs):
        self._real(*args, **kwargs)
        self.calls += 1
        if self.calls % self.every == 0:
            ctl, deadline = self.ov.ctl, time.monotonic() + _PATIENCE_S
            while int(ctl[ov_kernels._DONE]) < 1:
                assert time.monotonic() < deadline, "the helper thread took no environment in 60 s"
                time.sleep(1e-4)
            self.waits += 1


def _rollout(tracker_cfg: dict, steps: int, num_envs: int = 8, seed: int = 3, serial_from: int = -1,
             is_late=_never_late, monkeypatch: pytest.MonkeyPatch | None = None, on_step=None):
    env = TransformedEnv(make_env(num_envs, seed=seed, config=_WORLD), Tracker(tracker_cfg))
    act = _Actions(env, seed)
    td = env.reset()
    ov = env.transform.step_hook
    helper = None
    if ov is not None:
        ov.is_late = is_late
        if monkeypatch is not None:
            helper = _HelperTakesPart(monkeypatch, ov)
    outs = []
    for t in range(steps):
        if t == serial_from:  # as the contention back-off does: ten steps through the serial tracker
            ov._backoff_left = 10
        td, nxt = env.step_and_maybe_reset(act(td))
        outs.append(td["next", "tracks"].clone())
        if on_step is not None:
            on_step(t, ov)
        td = nxt
    return env, outs, helper


@pytest.fixture(scope="module")
def serial_rollout():
    """The serial tracker's 100-step rollout, the reference of the overlapped ones."""
    env, outs, _ = _rollout({"overlap": False}, steps=100)
    assert env.transform.overlap_status.startswith("off")
    return env, outs


def _assert_equals_serial(env_on, on, serial_rollout):
    env_off, off = serial_rollout
    assert sum(int(t["valid"].sum()) for t in on) > 0  # pedestrians were tracked at all
    for t, (a, b) in enumerate(zip(on, off, strict=True)):
        for k in a.keys():
            assert torch.equal(a[k], b[k]), (t, k)  # the same kernel on each environment: bit for bit
    s_on, s_off = env_on.transform.core.state, env_off.transform.core.state
    for k, v in s_on.tensors().items():
        assert torch.equal(v, getattr(s_off, k)), k
    # last_clusters reads the overlap's buffers: the same clusters as the serial tracker's last step
    ca, cb = env_on.transform.core.last_clusters, env_off.transform.core.last_clusters
    for k in ca:
        assert torch.equal(ca[k], cb[k]), k


@needs_overlap
def test_overlapped_tracker_equals_the_serial_tracker_bit_for_bit(serial_rollout, monkeypatch):
    # The back-off is pinned off (_never_late): only the ten serial steps forced at step 40 leave the overlap,
    # however busy the machine; the helper is waited for on every second step, so it certainly takes part.
    env_on, on, helper = _rollout(_ON, steps=100, serial_from=40, monkeypatch=monkeypatch)
    assert env_on.transform.overlap_status.startswith("on"), env_on.transform.overlap_status
    _assert_equals_serial(env_on, on, serial_rollout)
    ov = env_on.transform.step_hook
    assert ov.steps == 90 and ov.serial_steps == 10 and ov.backoffs == 0
    assert helper.waits == 45 and ov.helper_envs >= helper.waits  # the helper did take environments


@needs_overlap
def test_backoff_engages_after_four_late_joins_and_the_results_stay_serial(serial_rollout, monkeypatch):
    """The back-off driven by a scripted contention signal (one is_late call per join): joins 10..13 are late,
    so the overlap backs off after step 13 for _BACKOFF_MIN steps, then overlaps again; a clean spell resets
    the back-off length. The measured waits are ignored, so the schedule is exact on any machine, busy or not."""
    joins = itertools.count()
    late_joins = range(10, 14)
    seen = []

    def is_late(waited: float) -> bool:
        return next(joins) in late_joins

    def on_step(t, ov):
        seen.append((ov.steps, ov.serial_steps, ov.backoffs))

    env_on, on, helper = _rollout(_ON, steps=100, is_late=is_late, monkeypatch=monkeypatch, on_step=on_step)
    ov = env_on.transform.step_hook
    n = _BACKOFF_MIN
    assert seen[12] == (13, 0, 0)  # three late joins in a row (10, 11, 12) are not enough
    assert seen[13] == (14, 0, 1)  # the fourth engages the back-off
    assert seen[14 + n - 1] == (14, n, 1)  # steps 14 .. 14 + n - 1 went through the serial tracker
    assert seen[14 + n] == (15, n, 1)  # and then the overlap again
    assert (ov.steps, ov.serial_steps, ov.backoffs) == (100 - n, n, 1)
    assert ov._backoff == _BACKOFF_MIN and ov._backoff_left == 0  # the clean spell reset its length
    assert ov.helper_envs >= helper.waits > 0
    _assert_equals_serial(env_on, on, serial_rollout)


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
    # Bit for bit: one kernel, but the same compiled per-environment functions (_raycast_env, _noise_row).
    assert torch.equal(torch.from_numpy(out), ref)
    assert progress[8] == 5 and not progress[:8].any() and not progress[9:].any()


@needs_overlap
def test_a_step_that_fails_while_casting_cancels_and_the_next_step_works(monkeypatch):
    env = TransformedEnv(make_env(6, seed=0), Tracker(_ON))
    td = env.reset()
    assert env.transform.step_hook is not None
    env.transform.step_hook.is_late = _never_late  # the steps below overlap, whatever the load
    act = _Actions(env, 0)
    td, td_next = env.step_and_maybe_reset(act(td))

    def broken(*args, **kwargs):
        raise RuntimeError("ray caster failed")

    monkeypatch.setattr(sim_kernels, "scan_publish", broken)
    with pytest.raises(RuntimeError, match="ray caster failed"):
        env.step(act(td_next.clone()))  # the helper is waiting for row 0: it must give up, not hang
    monkeypatch.undo()
    ov = env.transform.step_hook
    assert ov._thread.is_alive() and int(ov.ctl[ov_kernels._CANCEL]) == 1
    assert int(ov.ctl[ov_kernels._DONE]) == 6  # every row claimed and given up: nothing left outstanding
    td, _ = env.step_and_maybe_reset(act(td_next))
    assert td["next", "tracks", "mean"].shape == (6, env.transform.core.cfg.max_tracks, 4)
    assert int(ov.ctl[ov_kernels._DONE]) == 6 and not int(ov.ctl[ov_kernels._CANCEL])  # the next step: all six


@needs_overlap
def test_no_overlap_when_a_transform_before_the_tracker_rewrites_the_scan():
    class ClipScan(Transform):
        def __init__(self):
            super().__init__(in_keys=["scan"], out_keys=["scan"])

        def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
            return obs.clamp_max(5.0)

        def _reset(self, tensordict, tensordict_reset):
            return self._call(tensordict_reset)

    env = TransformedEnv(make_env(4, seed=0), Compose(ClipScan(), Tracker(_ON)))
    env.reset()
    tracker = env.transform[1]
    assert tracker.overlap_status.startswith("off") and "ClipScan" in tracker.overlap_status
    assert tracker.step_hook is None and env.base_env.scan_hook is None


def test_overlap_is_off_by_default_and_validated():
    assert tracker_config({}).overlap is False
    env = TransformedEnv(make_env(4, seed=0), Tracker())
    env.reset()
    assert env.transform.step_hook is None and env.base_env.scan_hook is None
    assert env.transform.overlap_status == "off: TrackerConfig.overlap is False"
    with pytest.raises(ConfigError, match="overlap"):
        tracker_config({"overlap": "yes"})


@needs_overlap
def test_helper_thread_stops_on_close_and_copies_carry_no_thread():
    core = TrackerCore(_ON)
    ov = overlap.TrackerOverlap(core, 4)
    assert ov._thread.is_alive()
    assert pickle.loads(pickle.dumps(ov)) is None  # a copy sent to a worker process has no helper
    ov.close()  # posts the stop (and joins for up to 5 s)
    ov._thread.join(_PATIENCE_S)  # a loaded machine may take longer to schedule the helper's exit
    assert not ov._thread.is_alive()
    ov.close()  # idempotent


@needs_overlap
def test_a_new_tracker_state_restarts_the_helper_on_it():
    core = TrackerCore(_ON)
    ov = overlap.TrackerOverlap(core, 4)
    try:
        old = ov._thread
        core.state = core._empty(4)  # e.g. a user restoring a state: the bound arrays are stale
        with pytest.raises(RuntimeError, match="no scan"):
            ov.cast(np.zeros((4, 3), dtype=np.float32), _failing_publish)
        old.join(_PATIENCE_S)  # cast() stopped it (joining for up to 5 s); a loaded machine may need longer
        assert ov._thread is not old and ov._thread.is_alive() and not old.is_alive()
        # the step that never cast: its rows were cancelled, nothing hangs, nothing to collect
        assert int(ov.ctl[ov_kernels._DONE]) == 4 and ov.collect(torch.zeros(4, 360)) is None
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
    ov = overlap.TrackerOverlap(TrackerCore(_ON), 4)
    try:
        assert ov.is_late is overlap.late_by_the_clock  # the production rule, fed explicit waits here
        for _ in range(3):
            ov._contention(1e-6)  # prompt joins: nothing happens
        assert ov._backoff_left == 0 and ov.backoffs == 0
        ov._contention(5e-3)
        ov._contention(1e-6)
        ov._contention(5e-3)
        assert ov.backoffs == 0  # isolated late joins (a hiccup of the machine) do not count
        for _ in range(4):
            ov._contention(5e-3)  # the helper held four joins in a row up by 5 ms
        assert ov.backoffs == 1 and ov._backoff_left == _BACKOFF_MIN
        assert ov._backoff == 2 * _BACKOFF_MIN  # the next back-off, if contention persists, is longer
        ov.core.reset(None, batch=4)
        # serial while backing off: the hook declines without calling publish (which would raise)
        assert ov.cast(np.zeros((4, 3), dtype=np.float32), _failing_publish) is None and ov.serial_steps == 1
        for _ in range(60):
            ov._contention(1e-6)  # a clean spell: the back-off length starts again from the minimum
        assert ov._backoff == _BACKOFF_MIN
    finally:
        ov.close()



# --- the simulator's scan hook (NavEnv.set_scan_hook), with stand-in hooks: no helper thread needed --------


class _Declines:
    def __init__(self):
        self.calls = 0

    def cast(self, pose, publish):
        self.calls += 1
        return None


class _Publishes:
    def __init__(self):
        self.poses = []

    def cast(self, pose, publish):
        self.poses.append(pose.copy())
        out = np.full((pose.shape[0], 360), np.nan, dtype=np.float32)
        progress = np.zeros(16, dtype=np.int64)
        publish(out, progress, 3)
        assert progress[3] == pose.shape[0]  # every row published
        return torch.from_numpy(out)


def _scans(hook, steps=30, backend="auto"):
    env = make_env(4, seed=2, config={**_WORLD, "backend": backend})
    attached = env.set_scan_hook(hook)
    act = _Actions(env, 2)
    td, scans = env.reset(), []
    for _ in range(steps):
        td, nxt = env.step_and_maybe_reset(act(td))
        scans.append(td["next", "scan"])
        td = nxt
    return attached, torch.stack(scans), env


def test_a_scan_hook_that_declines_or_publishes_leaves_the_scans_unchanged():
    _, plain, _ = _scans(None)
    declines, publishes = _Declines(), _Publishes()
    ok_d, via_decline, _ = _scans(declines)
    ok_p, via_publish, env = _scans(publishes)
    assert ok_d and ok_p and declines.calls == 30 and len(publishes.poses) == 30  # every step, no reset
    assert torch.equal(via_decline, plain)
    assert torch.equal(via_publish, plain)  # scan_publish: the same kernels and the same random draws
    assert publishes.poses[-1].shape == (4, 3) and publishes.poses[-1].dtype == np.float32
    assert env.set_scan_hook(None) and env.scan_hook is None


def test_a_scan_hook_that_breaks_the_contract_is_refused():
    class Lies:
        def cast(self, pose, publish):
            return torch.zeros(pose.shape[0], 360)  # a scan without publishing

    class WrongShape:
        def cast(self, pose, publish):
            publish(np.zeros((pose.shape[0], 90), dtype=np.float32), np.zeros(16, dtype=np.int64), 0)

    for hook, error in ((Lies(), RuntimeError), (WrongShape(), ValueError)):
        env = make_env(2, seed=0)
        env.set_scan_hook(hook)
        td = env.reset()
        with pytest.raises(error, match="publish"):
            env.step(_Actions(env, 0)(td))


def test_the_torch_simulator_takes_no_scan_hook():
    env = make_env(2, seed=0, config={"backend": "torch"})
    assert not env.set_scan_hook(_Declines()) and env.scan_hook is None


def test_overlap_kernels_cache_is_stamped_with_the_files_they_compile_in(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    before = cache.stamp((a, b))
    b.write_text("y = 3\n")  # an edit in a dependency, not in the kernels' own file
    assert cache.stamp((a, b)) != before
    assert [p.name for p in cache.DEPENDENCIES] == ["kernels.py", "clustering.py", "_atomics.py", "syscalls.py"]
    if not (ov_kernels.AVAILABLE and cache.CACHE):
        pytest.skip("no cacheable overlap kernels here")
    locator = ov_kernels._helper_loop._cache._impl.locator
    assert isinstance(locator, cache.DependentLocator)
    assert locator.get_source_stamp()[1] == cache.stamp()  # the dependencies are part of the stamp
    # a kernel elsewhere keeps numba's own locator
    from dugmr.sim import kernels as sk

    assert not isinstance(sk._scan_publish_kernel._cache._impl.locator, cache.DependentLocator)
