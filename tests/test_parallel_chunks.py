"""Kernels that split the batch over numba threads (dugmr._numba.run_chunked) give the serial result bit for
bit: pedestrians, LiDAR, scan maps and the DUGM / DDGM+FI rasterisation (the tracker: test_tracker_transform).

Bit for bit is the right bar on any CPU: the threaded and the serial pass run the same compiled kernel,
``kernel(first, stride, ...)``, on independent environments, and numba compiles without fast-math (no
reassociation, no FMA contraction), so the split cannot change an operation."""

from __future__ import annotations

import pytest
import torch

import dugmr
from dugmr.observations import OBSERVATIONS
from dugmr.observations.config import ObservationConfig
from dugmr.sim import kernels

numba = pytest.importorskip("numba")
pytestmark = pytest.mark.skipif(
    not kernels.AVAILABLE or numba.config.NUMBA_NUM_THREADS < 2, reason="needs numba with two threads"
)


@pytest.fixture(autouse=True)
def _split_under_any_layer(monkeypatch):
    """The default workqueue layer runs kernels serially; let them split here (the result must not differ)."""
    import dugmr._numba

    monkeypatch.setattr(dugmr._numba, "PARALLEL_LAYERS", (*dugmr._numba.PARALLEL_LAYERS, "workqueue", "default"))


def _twice(fn):
    """fn() with two numba threads and with one."""
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        a = fn()
        numba.set_num_threads(1)
        b = fn()
    finally:
        numba.set_num_threads(threads)
    return a, b


def _random_steps(env, steps, seed):
    """Yield each step's output under uniform random actions."""
    td = env.reset()
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        td["action"] = torch.rand(td.batch_size[0], 2, generator=g) * 2 - 1
        td = env.step(td)["next"]
        yield td


def test_env_steps_equal():
    def rollout():
        env = dugmr.make_env(num_envs=8, seed=4)
        out = []
        for td in _random_steps(env, 30, seed=1):
            s = env.world_state()
            out.append((td["scan"].clone(), s["ped_pos"].clone(), s["pose"].clone()))
        return out

    par, ser = _twice(rollout)
    for (a, b, c), (x, y, z) in zip(par, ser, strict=True):
        assert torch.equal(a, x) and torch.equal(b, y) and torch.equal(c, z)


@pytest.mark.parametrize("name", ["dugm", "ddgm_fi", "ogm"])
def test_grid_observations_equal(name):
    tds = [td.clone() for td in _random_steps(dugmr.make_env(num_envs=8, seed=6, tracks=True), 25, seed=3)]
    assert any(bool(t["tracks", "valid"].any()) for t in tds)
    t = OBSERVATIONS[name](ObservationConfig(name=name))
    par, ser = _twice(lambda: [t.compute(x) for x in tds])
    for a, b in zip(par, ser, strict=True):
        assert torch.equal(a, b)
