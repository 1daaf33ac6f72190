"""``Tracker`` as a TorchRL transform: specs, resets, batching, backends (the TorchRL transform checklist)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from dugmr import make_env
from dugmr.perception import Tracker, TrackerConfig, TrackerCore
from dugmr.perception import kernels as perception_kernels
from dugmr.perception.kernels import _STATE_ORDER
from dugmr.perception.synthetic import odom_of, scan_of
from dugmr.perception.tracking import OUTPUT_KEYS, TrackState

M = TrackerConfig().max_tracks  # track slots (conf/perception/tracker.yaml)


def _rollout_inputs(b: int, steps: int, seed: int = 0) -> list[tuple[torch.Tensor, torch.Tensor]]:
    env = make_env(b, seed=seed, max_steps=100000)
    td = env.reset()
    out = [(td["scan"].clone(), td["odom"].clone())]
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        td["action"] = torch.rand(b, 2, generator=gen) * 2 - 1
        td = env.step(td)["next"]
        out.append((td["scan"].clone(), td["odom"].clone()))
    return out


@pytest.fixture(scope="module")
def inputs() -> list[tuple[torch.Tensor, torch.Tensor]]:
    return _rollout_inputs(3, 60)


@pytest.mark.parametrize("b", [1, 3])
def test_check_env_specs(b):
    env = TransformedEnv(make_env(b, seed=0, max_steps=15), Tracker())
    check_env_specs(env)
    spec = env.observation_spec["tracks"]
    assert spec["mean"].shape == (b, M, 4) and spec["cov"].shape == (b, M, 4, 4)
    assert spec["valid"].dtype == torch.bool and spec["id"].dtype == torch.int64


def test_rollout_keys_shapes_and_untouched_keys():
    env = TransformedEnv(make_env(2, seed=0, max_steps=12), Compose(StepCounter(), Tracker()))
    base = make_env(2, seed=0, max_steps=12)
    td = env.rollout(30, break_when_any_done=False)
    first = td["action"][:, 0]
    ref = base.rollout(
        30, break_when_any_done=False, policy=TensorDictModule(first.clone, in_keys=[], out_keys=["action"])
    )
    tracks = td["next", "tracks"]
    assert set(tracks.keys()) == set(OUTPUT_KEYS)
    assert tracks["mean"].shape == (2, 30, M, 4) and tracks["mean"].dtype == torch.float32
    assert tracks["age"].dtype == torch.float32 and tracks["hits"].dtype == torch.int64
    # Invalid slots: mean 0, covariance I, id -1.
    inv = ~tracks["valid"]
    assert bool((tracks["mean"][inv] == 0).all()) and bool((tracks["id"][inv] == -1).all())
    assert bool((tracks["cov"][inv] == torch.eye(4)).all())
    # The transform leaves the env's own keys alone.
    assert torch.equal(td["next", "scan"][:, 0], ref["next", "scan"][:, 0])


def test_never_reads_ground_truth():
    tracker = Tracker()
    env = make_env(2, seed=0)
    td = env.reset()
    stripped = td.exclude("truth")
    a = tracker._reset(TensorDict({}, batch_size=[2]), stripped.clone())
    assert "tracks" in a.keys()


def test_partial_reset_clears_only_that_environment():
    env = TransformedEnv(make_env(2, seed=1, max_steps=100000), Tracker())
    td = env.reset()
    for _ in range(40):
        td = env.rand_action(td)
        td = env.step(td)["next"]
    core = env.transform.core
    before = core.state.clone()
    assert bool(before.alive[0].any()) and bool(before.alive[1].any())
    reset_td = TensorDict({"_reset": torch.tensor([[False], [True]])}, batch_size=[2])
    out = env.reset(reset_td)
    after = core.state
    assert torch.equal(after.alive[0], before.alive[0]) and torch.equal(after.tid[0], before.tid[0])
    assert torch.equal(after.x[0], before.x[0]) and torch.equal(after.smap[0], before.smap[0])
    # Env 1 starts again: at most the tentative tracks of its first scan, ids from 0, a fresh map.
    assert not bool(after.confirmed[1].any()) and int(after.next_id[1]) == int(after.alive[1].sum())
    assert int(after.tick[1]) == 1
    assert not bool(out["tracks", "valid"][1].any())


def test_batched_equals_per_environment(inputs):
    # Bit for bit: one backend (numba, the CPU default), the same compiled kernel, independent environments.
    batched = TrackerCore()
    singles = [TrackerCore() for _ in range(3)]
    for scan, odom in inputs:
        out = batched.step(scan, odom)
        for i, core in enumerate(singles):
            one = core.step(scan[i : i + 1], odom[i : i + 1])
            for k in OUTPUT_KEYS:
                assert torch.equal(out[k][i : i + 1], one[k]), k


# The numba kernel against the torch reference: the same float64 operations, equal to a few ulps rather than to
# the bit on every CPU (torch's elementwise sqrt is not always correctly rounded, library cos/sin may differ by
# an ulp; see tests/test_perception_clustering.py). Measured here: float64 states within 1.3e-15 (|x| <= 3.1 m,
# a few ulps) after 60 steps.
# - float64 state: rtol = atol = 1e-9, a deliberate allowance for rounding differences that grow along a long
#   rollout (Kalman updates, resets), ~1e6 x the differences seen and ~1e6 x below the tracker's resolution (mm).
# - float32 outputs: float32 roundings of those states, so 1 float32 ulp (1.2e-7 relative) apart at most;
#   rtol=1e-5 / atol=1e-6 (m, m/s, s) leaves room for float32 arithmetic after the cast.
# - integer and boolean outputs and states (ids, hits, flags, the static map, kept clusters): exactly, as the
#   rollout keeps every decision clear of rounding: the torch reference on inputs perturbed by a relative
#   PERTURBATION (~4.5e6 ulps, far beyond any rounding difference between the backends) decides the same.
PERTURBATION = 1e-9


def _scrambled_state(b: int, m: int, cells: int, seed: int) -> TrackState:
    """A state with every element set to a random value (no fill value by accident)."""
    st = TrackState.empty(b, m, cells)
    g = torch.Generator().manual_seed(seed)
    for t in st.tensors().values():
        if t.dtype == torch.bool:
            t.copy_(torch.rand(t.shape, generator=g) < 0.5)
        elif t.dtype.is_floating_point:
            t.copy_(torch.randn(t.shape, generator=g, dtype=t.dtype) + 3.0)
        else:
            t.copy_(torch.randint(1, 1000, t.shape, generator=g))
    return st


@pytest.mark.skipif(not perception_kernels.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize("mask", [None, [True, False, True, True, False], [False] * 5])
def test_reset_kernel_equals_track_state_reset(mask):
    """perception.kernels.reset (the numba path of TrackerCore.reset) against TrackState.reset_: the same fill
    values in the masked environments, the others untouched (assignments only: compared exactly)."""
    m = None if mask is None else torch.tensor(mask)
    ref, got = _scrambled_state(5, 4, 10, seed=3), _scrambled_state(5, 4, 10, seed=3)
    before = ref.clone()
    ref.reset_(m)
    perception_kernels.reset((None,) * 6 + tuple(t.numpy() for t in (getattr(got, k) for k in _STATE_ORDER)), m)
    empty = TrackState.empty(5, 4, 10)
    rows = torch.ones(5, dtype=torch.bool) if m is None else m
    for k, v in got.tensors().items():
        assert torch.equal(v, getattr(ref, k)), k
        assert torch.equal(v[rows], getattr(empty, k)[rows]), k  # the empty state's values
        assert torch.equal(v[~rows], getattr(before, k)[~rows]), k


# 6 slots and 0.2 s of reporting a coasting track: the slots fill up, so births evict hidden tracks (the
# test asserts that some do).
FEW_SLOTS = {"max_tracks": 6, "association": {"report_max_misses": 2}}
# A wide stitching reach, so that newly confirmed tracks take hidden tracks' ids (the test asserts some do).
STITCH = {"association": {"report_max_misses": 2, "stitch_growth": 3.0, "stitch_max_dist": 3.0, "stitch_max_dv": 3.0}}
# The IMM with the two coordinated-turn models (four models per track), and with the turns but no manoeuvre model.
TURNS = {"kalman": {"turn_rate": 90.0, "turn_enter": 0.02, "turn_leave": 0.1}}
TURNS_ONLY = {"kalman": {"turn_rate": 120.0, "manoeuvre_accel_std": 0.0}}


@pytest.mark.skipif(not perception_kernels.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize(
    "cfg", [{}, FEW_SLOTS, STITCH, TURNS, TURNS_ONLY], ids=["default", "few_slots", "stitch", "turns", "turns_only"]
)
def test_numba_kernel_equals_torch_reference(inputs, cfg):
    fast, ref = TrackerCore({**cfg, "backend": "numba"}), TrackerCore({**cfg, "backend": "torch"})
    moved = TrackerCore({**cfg, "backend": "torch"})  # the reference on perturbed inputs (the exactness precondition)
    evictions = stitches = 0
    assert fast.use_numba and not ref.use_numba
    gen = torch.Generator().manual_seed(0)
    pgen = torch.Generator().manual_seed(1)
    for t, (scan, odom) in enumerate(inputs):
        active = None if t % 7 else torch.rand(3, generator=gen) < 0.5  # partial steps, as in a reset
        if t % 20 == 19:
            mask = torch.tensor([True, False, False])
            fast.reset(mask)
            ref.reset(mask)
            moved.reset(mask)
        before = None if ref.state is None else ref.state.clone()
        a, b = fast.step(scan, odom, active), ref.step(scan, odom, active)
        if before is not None:  # a confirmed track not due for deletion gave its slot to a newborn
            kept = before.alive & before.confirmed & (before.misses + 1 < ref.cfg.association.max_misses)
            evictions += int((kept & ref.state.alive & (ref.state.tid != before.tid)).sum())
            # a tentative track confirmed under another id: it took a hidden track's
            took = before.alive & ~before.confirmed & ref.state.confirmed & (ref.state.tid != before.tid)
            stitches += int(took.sum())
        du = torch.rand(scan.shape, generator=pgen, dtype=torch.float64) * 2 - 1
        dw = torch.rand(odom.shape, generator=pgen, dtype=torch.float64) * 2 - 1
        c = moved.step(scan.double() * (1 + PERTURBATION * du), odom.double() + PERTURBATION * dw, active)
        for k in OUTPUT_KEYS:
            if a[k].dtype.is_floating_point:
                torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6, msg=k)
            else:
                assert torch.equal(b[k], c[k]), ("a decision within rounding of its threshold", t, k)
                assert torch.equal(a[k], b[k]), (t, k)
        for k, v in fast.state.tensors().items():
            w = getattr(ref.state, k)
            if v.dtype.is_floating_point:
                torch.testing.assert_close(v, w, rtol=1e-9, atol=1e-9, msg=k)
            else:
                assert torch.equal(w, getattr(moved.state, k)), ("a decision within rounding of its threshold", t, k)
                assert torch.equal(v, w), (t, k)
        # Clusters are diagnostics of the environments stepped; the kernel skips the inactive ones.
        rows = slice(None) if active is None else active
        ca, cb = fast.last_clusters, ref.last_clusters
        assert torch.equal(cb["valid"][rows], moved.last_clusters["valid"][rows])
        assert torch.equal(ca["valid"][rows], cb["valid"][rows])
        # centres (m, float64): assert_close's float64 default (rtol = atol = 1e-7), ~1e8 x a few ulps of 10 m
        torch.testing.assert_close(ca["centre"][rows], cb["centre"][rows])
    assert fast._pool.reused > 0  # the outputs came from reused blocks too (written only where they change)
    assert cfg != FEW_SLOTS or evictions > 0, "the few-slot case must exercise evictions"
    assert cfg != STITCH or stitches > 0, "the stitch case must exercise stitching"


def test_hungarian_backend_tracks_known_pedestrians():
    # Independent truth: two pedestrians on known straight lines in a hand-made scene (the robot still at the
    # origin, so the robot frame is the world frame). Their gates never overlap (3 m apart, gate_max_dist 1 m),
    # where the Hungarian optimum and greedy assignment coincide: the same torch pipeline with greedy must give
    # the same outputs bit for bit, and the tracks must sit on the pedestrians with their velocity.
    hung = TrackerCore({"association": {"method": "hungarian"}})
    greedy = TrackerCore({"backend": "torch"})
    assert not hung.use_numba and not greedy.use_numba
    gen = torch.Generator().manual_seed(3)
    pose, vel = (0.0, 0.0, 0.0), (0.0, 0.4)
    for t in range(60):
        tt = t * 0.1
        peds = [(3.0, -1.5 + vel[1] * tt), (3.0, 1.5 + vel[1] * tt)]
        scan = scan_of(pose, circles=[(*p, 0.24) for p in peds], noise_std=0.01, generator=gen)
        h, g = hung.step(scan, odom_of(pose)), greedy.step(scan, odom_of(pose))
        for k in OUTPUT_KEYS:
            assert torch.equal(h[k], g[k]), (t, k)
        if t < 15:
            continue
        mean, ok = h["mean"].reshape(-1, h["mean"].shape[-1]), h["valid"].reshape(-1)
        assert int(ok.sum()) == 2, t
        ids = set()
        for p in peds:
            d = torch.linalg.vector_norm(mean[:, :2] - torch.tensor(p), dim=-1).masked_fill(~ok, float("inf"))
            j = int(d.argmin())
            assert float(d[j]) < 0.1, (t, p, float(d[j]))  # on the pedestrian (m)
            torch.testing.assert_close(mean[j, 2:4], torch.tensor(vel), atol=0.15, rtol=0)  # its velocity (m/s)
            ids.add(int(h["id"].reshape(-1)[j]))
        assert len(ids) == 2


def test_in_a_replay_buffer_and_standalone(inputs):
    tracker = Tracker()
    scan, odom = inputs[5]
    td = tracker(TensorDict({"scan": scan, "odom": odom}, batch_size=[3]))
    rb = ReplayBuffer(storage=LazyTensorStorage(10))
    rb.extend(td)
    sample = rb.sample(2)
    assert sample["tracks", "cov"].shape == (2, M, 4, 4)


def test_wrong_scan_length_in_a_tensordict():
    tracker = Tracker()
    with pytest.raises(ValueError, match="360"):
        tracker(TensorDict({"scan": torch.ones(2, 180), "odom": torch.zeros(2, 5)}, batch_size=[2]))


@pytest.mark.skipif(not perception_kernels.AVAILABLE, reason="numba not installed")
def test_parallel_chunks_equal_one_serial_pass(monkeypatch):
    """With several numba threads the batch is split into interleaved slices (dugmr._numba.run_chunked):
    the same tracks as one serial pass, bit for bit, on a rollout with partial steps. (Bit for bit holds on
    any CPU: both passes run the same compiled kernel, ``kernel(first, stride, ...)``, on independent
    environments, and numba compiles without fast-math, so the split cannot change an operation.)"""
    import numba

    import dugmr._numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread here")
    # the default workqueue layer runs the kernel serially; split it here (the result must not differ)
    monkeypatch.setattr(dugmr._numba, "PARALLEL_LAYERS", (*dugmr._numba.PARALLEL_LAYERS, "workqueue", "default"))
    env = make_env(num_envs=8, seed=11)
    td = env.reset()
    gen = torch.Generator().manual_seed(2)
    par, ser = TrackerCore(), TrackerCore()
    threads = numba.get_num_threads()
    try:
        for t in range(40):
            td["action"] = torch.rand(8, 2, generator=gen) * 2 - 1
            td = env.step(td)["next"]
            active = None if t % 5 else torch.rand(8, generator=gen) < 0.5
            numba.set_num_threads(2)
            a = par.step(td["scan"], td["odom"], active)
            numba.set_num_threads(1)
            b = ser.step(td["scan"], td["odom"], active)
            numba.set_num_threads(threads)
            for k in OUTPUT_KEYS:
                assert torch.equal(a[k], b[k]), (t, k)
    finally:
        numba.set_num_threads(threads)
    assert bool(par.state.alive.any())


def test_a_copied_tracker_core_steps_its_own_state():
    import copy

    core = TrackerCore()
    scan, odom = torch.full((2, 360), float("inf")), torch.zeros(2, 5)
    scan[:, 10:16] = 2.0  # a small object ahead
    core.step(scan, odom)
    twin = copy.deepcopy(core)
    a, b = core.step(scan, odom), twin.step(scan, odom)
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert int(twin.state.tick[0]) == 2 and int(core.state.tick[0]) == 2  # each state advanced, once


@pytest.mark.skipif(not perception_kernels.AVAILABLE, reason="numba not installed")
def test_output_blocks_are_reused_only_once_released(inputs):
    """kernels.OutputPool: a step never writes into outputs (or views of them) that the caller still holds, and
    reuses a block once they are gone; a reused block gives the same outputs as a fresh one."""
    core, fresh = TrackerCore({"backend": "numba"}), TrackerCore({"backend": "numba"})
    fresh._pool = None  # every step into new blocks (kernels.output_blocks)
    held, copies, ptrs = [], [], []
    for t, (scan, odom) in enumerate(inputs[:30]):
        out, ref = core.step(scan, odom), fresh.step(scan, odom)
        for k in OUTPUT_KEYS:
            assert torch.equal(out[k], ref[k]), (t, k)
        if t < 10:  # held: never overwritten
            held.append(out)
            copies.append({k: v.clone() for k, v in out.items()})
        elif t == 10:  # only a view of one output is held: its block stays out of use
            view = out["cov"][:, :2]
            view_copy, view_ptr = view.clone(), out["cov"].data_ptr()
        else:
            ptrs.append(out["mean"].data_ptr())
        del out
    for h, c in zip(held, copies, strict=True):
        for k in OUTPUT_KEYS:
            assert torch.equal(h[k], c[k]), k
    assert torch.equal(view, view_copy) and view_ptr not in ptrs
    assert core._pool.reused > 0 and len(set(ptrs)) < len(ptrs)  # released blocks were taken again
