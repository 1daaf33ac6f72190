"""Observation family: grid convention, S_t / U_t, DUGM against an independent reference, transform checklist."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

import dugmr
from dugmr.observations import DUGM, OBSERVATIONS, LidarHistory
from dugmr.observations.config import GridConfig, ObservationConfig, PredictionConfig
from dugmr.observations.grid import ScanGrid, cell_centres, point_to_cell
from dugmr.observations.prediction import dugm_map, fixed_inflation, predict, rasterize, rasterize_dense
from dugmr.sim.config import EnvConfig

GRID = GridConfig()


# --- grid convention --------------------------------------------------------------------------------------


def test_cell_convention_hand_values():
    g = cell_centres(GRID)
    assert g.shape == (64, 64, 2)
    assert torch.allclose(g[0, 0], torch.tensor([7.875, 7.875]))  # front-left corner cell
    assert torch.allclose(g[63, 63], torch.tensor([-7.875, -7.875]))
    # a pedestrian 2 m straight ahead falls in row 24, column 32 (docs/observations.md)
    r, c, inside = point_to_cell(torch.tensor([[2.0, 0.0]]), GRID)
    assert (r.item(), c.item(), bool(inside)) == (24, 32, True)
    # 1 m to the left: row 32 (x = 0 rounds to the rear cell), column 28
    r, c, _ = point_to_cell(torch.tensor([[0.0, 1.0]]), GRID)
    assert (r.item(), c.item()) == (32, 28)
    # outside the 16 m square
    inside = point_to_cell(torch.tensor([[8.0, 0.0], [8.01, 0.0], [-8.0, 0.0], [0.0, -8.0]]), GRID)[2]
    assert inside.tolist() == [True, False, False, False]  # the grid covers (-8, 8] on each axis


def test_point_to_cell_contains_its_centre():
    g = cell_centres(GRID).reshape(-1, 2)
    r, c, inside = point_to_cell(g, GRID)
    assert inside.all()
    assert torch.equal(r * 64 + c, torch.arange(64 * 64))


def _scan(ranges: dict[int, float], default: float = float("inf")) -> torch.Tensor:
    s = torch.full((1, 360), default)
    for i, v in ranges.items():
        s[0, i] = v
    return s


def test_endpoint_of_beam_zero_lands_two_metres_ahead():
    sg = ScanGrid(GRID, 360, 0.089)
    s = sg.endpoints(_scan({0: 2.0}))
    assert s.sum() == 1 and s[0, 24, 32] == 1


def test_unsafe_map_behind_wall_and_beyond_invalid_beams():
    sg = ScanGrid(GRID, 360, 0.089)
    scan = torch.full((1, 360), 3.0)
    scan[0, 80:101] = float("inf")  # invalid around 90 degrees (left)
    _, u = sg.maps(scan)
    r, c, _ = point_to_cell(torch.tensor([[2.0, 0.0], [4.5, 0.0], [0.0, 1.5], [0.0, -1.5], [0.05, 0.05]]), GRID)
    got = u[0, r, c].tolist()
    assert got == [0.0, 1.0, 1.0, 0.0, 0.0]  # free ahead, unsafe behind the 3 m wall, unsafe left, free right


def test_all_invalid_scan_is_all_unsafe_but_footprint():
    sg = ScanGrid(GRID, 360, 0.089)
    s, u = sg.maps(torch.full((2, 360), float("inf")))
    assert s.sum() == 0
    assert u[:, 31:33, 31:33].sum() == 0  # cells under the robot are free
    assert u.sum() == 2 * (64 * 64 - 4)


# --- DUGM against an independent float64 reference ---------------------------------------------------------


def _reference_dugm(mean: np.ndarray, cov: np.ndarray, valid: np.ndarray, p: PredictionConfig) -> np.ndarray:
    """Straight from the paper's equations, one track and one tau at a time, every cell (float64 numpy)."""
    n, res = 64, 0.25
    out = np.zeros((mean.shape[0], n, n))
    sa_i, sv_i, lm_i = (
        math.sqrt(p.s_a[0] * p.s_a[1]),
        math.sqrt(p.s_v[0] * p.s_v[1]),
        math.sqrt(p.lambda_max[0] * p.lambda_max[1]),
    )
    for b in range(mean.shape[0]):
        for m in range(mean.shape[1]):
            if not valid[b, m]:
                continue
            pos, vel, P = mean[b, m, :2], mean[b, m, 2:], cov[b, m]
            speed = np.linalg.norm(vel)
            vbar = vel * min(1.0, p.speed_cap / speed) if speed > 0 else vel
            if speed < p.isotropic_speed:
                e1, s_a, s_v, lmax = np.array([1.0, 0.0]), (sa_i, sa_i), (sv_i, sv_i), (lm_i, lm_i)
            else:
                e1, s_a, s_v, lmax = vel / speed, p.s_a, p.s_v, p.lambda_max
            e2 = np.array([-e1[1], e1[0]])
            Bm = np.stack([e1, e2], axis=1)
            Tv = Bm @ np.diag(np.sqrt(s_v)) @ Bm.T
            T = np.eye(4)
            T[2:, 2:] = Tv
            Ps = T @ P @ T.T
            for tau in p.taus:
                mu = pos + tau * vbar
                F = np.array([[1, 0, tau, 0], [0, 1, 0, tau]], dtype=float)
                Ppp = F @ Ps @ F.T
                var = []
                for d, e in enumerate((e1, e2)):
                    s2 = e @ Ppp @ e + 0.25 * (p.sigma_a * s_a[d]) ** 2 * tau**4 + p.eps
                    var.append(min(max(s2, p.lambda_min), lmax[d]))
                Sigma = Bm @ np.diag(var) @ Bm.T
                Si = np.linalg.inv(Sigma)
                for i in range(n):
                    for j in range(n):
                        g = np.array([(n / 2 - 0.5 - i) * res, (n / 2 - 0.5 - j) * res])
                        d2 = (g - mu) @ Si @ (g - mu)
                        if d2 <= p.chi2_max:
                            out[b, i, j] = max(out[b, i, j], math.exp(-0.5 * d2))
    return out


def _random_tracks(seed: int, b: int = 2, m: int = 3) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    mean = torch.cat([torch.rand(b, m, 2, generator=g) * 8 - 4, torch.randn(b, m, 2, generator=g) * 0.6], -1)
    mean[0, 0, 2:] = torch.tensor([0.01, -0.02])  # one slow track: isotropic branch
    a = torch.randn(b, m, 4, 4, generator=g) * 0.08
    cov = a @ a.transpose(-1, -2) + 0.005 * torch.eye(4)
    valid = torch.ones(b, m, dtype=torch.bool)
    valid[1, 2] = False
    return mean.double(), cov.double(), valid


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("path", ["fused-numba", "numba", "torch"])
def test_dugm_matches_independent_reference(seed, path):
    p = PredictionConfig()
    mean, cov, valid = _random_tracks(seed)
    ref = _reference_dugm(mean.numpy(), cov.numpy(), valid.numpy(), p)
    if path == "fused-numba":  # what the DUGM transform runs on CPU
        got = dugm_map(mean, cov, valid, p, GRID, "numba").double().numpy()
    else:
        got = rasterize(predict(mean, cov, valid, p), GRID, p.chi2_max, path).double().numpy()
    assert np.abs(got - ref).max() < 1e-5


def test_variance_caps_and_isotropic_branch():
    p = PredictionConfig()
    mean, cov, valid = _random_tracks(3)
    g = predict(mean, cov * 50, valid, p)  # large covariances hit the caps
    iso = torch.linalg.vector_norm(mean[..., 2:], dim=-1) < p.isotropic_speed
    lm_i = math.sqrt(0.64 * 0.09)
    assert (g.var_par[~iso] <= 0.64 + 1e-12).all() and (g.var_perp[~iso] <= 0.09 + 1e-12).all()
    assert (g.var_par[iso] <= lm_i + 1e-12).all() and (g.var_perp[iso] <= lm_i + 1e-12).all()
    assert torch.allclose(g.var_par[~iso][..., -1], torch.tensor(0.64, dtype=torch.float64))
    assert (g.var_par >= p.lambda_min).all()
    assert torch.equal(g.e_par[iso], torch.tensor([[1.0, 0.0]], dtype=torch.float64).expand(int(iso.sum()), 2))


def test_cells_outside_chi2_support_are_zero():
    p = PredictionConfig()
    mean = torch.tensor([[[1.0, 0.5, 0.5, 0.0]]], dtype=torch.float64)
    cov = (0.01 * torch.eye(4, dtype=torch.float64))[None, None]
    valid = torch.ones(1, 1, dtype=torch.bool)
    g = predict(mean, cov, valid, p)
    d = rasterize(g, GRID, p.chi2_max, "numba")[0]
    nonzero = d > 0
    assert nonzero.any()
    assert d[nonzero].min() >= math.exp(-0.5 * p.chi2_max) - 1e-6  # support ends at chi2_max
    # far from every predicted centre (behind the robot) the map is exactly zero
    r, c, _ = point_to_cell(torch.tensor([[-4.0, 0.0]]), GRID)
    assert d[r, c] == 0


def test_ddgm_fi_uses_the_caps():
    p = PredictionConfig()
    mean, _, valid = _random_tracks(0)
    g = fixed_inflation(mean, valid, p)
    moving = torch.linalg.vector_norm(mean[..., 2:], dim=-1) >= p.isotropic_speed
    assert torch.all(g.var_par[moving] == 0.64) and torch.all(g.var_perp[moving] == 0.09)


def test_dense_and_windowed_rasterisation_agree_on_many_tracks():
    p = PredictionConfig()
    mean, cov, valid = _random_tracks(5, b=3, m=6)
    g = predict(mean, cov, valid, p)
    assert torch.allclose(
        rasterize(g, GRID, p.chi2_max, "numba").double(), rasterize_dense(g, GRID, p.chi2_max), atol=1e-6
    )


# --- transform checklist ---------------------------------------------------------------------------------


def _sensor_td(b: int = 2, m: int = 4) -> TensorDict:
    mean, cov, valid = _random_tracks(7, b=b, m=m)
    scan = torch.full((b, 360), 4.0)
    scan[:, 100:120] = float("inf")
    return TensorDict(
        {
            "scan": scan,
            "local_goal": torch.tensor([[1.0, 1.0]]).expand(b, 2).clone(),
            "prev_command": torch.tensor([[0.11, -1.42]]).expand(b, 2).clone(),
            "tracks": {"mean": mean.float(), "cov": cov.float(), "valid": valid},
            "truth": {"ped_pos": torch.zeros(b, 5, 2)},
        },
        batch_size=[b],
    )


@pytest.mark.parametrize("name", sorted(OBSERVATIONS))
def test_transform_standalone_on_tensordict(name):
    t = OBSERVATIONS[name](ObservationConfig(name=name))
    td = _sensor_td()
    truth_before = td["truth"].clone()
    out = t._call(td.clone())
    key = "history" if name == "lidar_history" else "grid"
    arr = out["observation", key]
    assert arr.dtype == torch.float16 and arr.shape[0] == 2
    assert torch.isfinite(arr.float()).all() and arr.float().min() >= -1 and arr.float().max() <= 1
    q = out["observation", "scalars"]
    assert torch.allclose(q[0], torch.tensor([math.sqrt(2) / 2.5, 0.25, 0.5, -0.5]), atol=1e-6)
    assert torch.equal(out["truth"]["ped_pos"], truth_before["ped_pos"])  # untouched keys stay untouched
    # never reads ground truth: works without it
    t2 = OBSERVATIONS[name](ObservationConfig(name=name))
    no_truth = td.clone()
    del no_truth["truth"]
    assert torch.equal(t2._call(no_truth)["observation", key], arr)


@pytest.mark.parametrize("name", sorted(OBSERVATIONS))
def test_transform_in_env_passes_check_env_specs(name):
    env = dugmr.make_env(num_envs=2, observation=name, seed=0)
    check_env_specs(env)
    td = env.rollout(4, break_when_any_done=False)
    assert ("next", "observation", "scalars") in td.keys(True)


def _fixed_policy(td: TensorDict) -> TensorDict:
    return td.set("action", torch.tensor([[0.5, 0.3], [-0.2, -0.8]]).expand(*td.batch_size, 2).clone())


def _rollout_with(*transforms):
    base = dugmr.make_env(num_envs=2, seed=0, max_steps=100000)
    env = TransformedEnv(base, Compose(*transforms)) if transforms else base
    check_env_specs(env)
    env.set_seed(0)  # check_env_specs stepped the env: the rollouts start from the same seed
    return env.rollout(6, policy=_fixed_policy, break_when_any_done=False)


def test_transforms_composed_with_others():
    # Two observation transforms (OGM and LiDAR history, different array keys, the same scalars) and a TorchRL
    # StepCounter in one Compose. The truth is each transform alone on the same env, seed and actions, and the
    # bare env for the keys none of them writes.
    cfg = EnvConfig()
    both = _rollout_with(
        OBSERVATIONS["ogm"](ObservationConfig(name="ogm"), cfg),
        StepCounter(),
        LidarHistory(ObservationConfig(name="lidar_history"), cfg),
    )
    ogm = _rollout_with(OBSERVATIONS["ogm"](ObservationConfig(name="ogm"), cfg))
    hist = _rollout_with(LidarHistory(ObservationConfig(name="lidar_history"), cfg))
    bare = _rollout_with()
    for nxt in ((), ("next",)):
        assert torch.equal(both[(*nxt, "observation", "grid")], ogm[(*nxt, "observation", "grid")])
        assert torch.equal(both[(*nxt, "observation", "history")], hist[(*nxt, "observation", "history")])
        assert torch.equal(both[(*nxt, "observation", "scalars")], ogm[(*nxt, "observation", "scalars")])
        assert torch.equal(both[(*nxt, "observation", "scalars")], hist[(*nxt, "observation", "scalars")])
        for key in ("scan", "odom", "local_goal", "prev_command"):
            assert torch.equal(both[(*nxt, key)], bare[(*nxt, key)]), key  # untouched
    assert torch.equal(both["next", "reward"], bare["next", "reward"])
    assert both["next", "step_count"][:, :, 0].tolist() == [[1, 2, 3, 4, 5, 6]] * 2  # StepCounter did its part
    assert ("observation", "history") not in ogm.keys(True) and ("observation", "grid") not in hist.keys(True)


def test_wrong_scan_length_is_a_clear_error():
    t = DUGM()
    td = _sensor_td()
    td["scan"] = torch.ones(2, 359)
    with pytest.raises(ValueError, match="expected 360"):
        t._call(td)


def test_nan_beams_are_invalid():
    sg_scan = torch.full((1, 360), 3.0)
    nan_scan = sg_scan.clone()
    nan_scan[0, 80:101] = float("nan")
    inf_scan = sg_scan.clone()
    inf_scan[0, 80:101] = float("inf")
    t = OBSERVATIONS["ogm"]()
    a = t.compute(TensorDict({"scan": nan_scan}, [1]))
    b = t.compute(TensorDict({"scan": inf_scan}, [1]))
    assert torch.equal(a, b)


def test_lidar_history_order_and_reset():
    h = LidarHistory(ObservationConfig(name="lidar_history"))
    frames = [torch.full((2, 360), float(r)) for r in (1.0, 2.0, 3.0, 4.0, 5.0)]
    for f in frames:
        out = h.compute(TensorDict({"scan": f}, [2]))
    ranges = out[0, 0::2, 0].float() * 8.0
    assert torch.allclose(ranges, torch.tensor([2.0, 3.0, 4.0, 5.0]), atol=1e-2)  # oldest to newest
    # a partial reset (env 0): env 0 refilled with its first scan, env 1 untouched (no frame added)
    h.reset_state(torch.tensor([True, False]))
    out = h.compute_reset(TensorDict({"scan": torch.full((2, 360), 6.0)}, [2]), torch.tensor([True, False]))
    assert torch.allclose(out[0, 0::2, 0].float() * 8, torch.full((4,), 6.0), atol=1e-2)  # reset env refilled
    assert torch.allclose(out[1, 0::2, 0].float() * 8, torch.tensor([2.0, 3.0, 4.0, 5.0]), atol=1e-2)
    out = h.compute(TensorDict({"scan": torch.full((2, 360), 7.0)}, [2]))
    assert torch.allclose(out[0, 0::2, 0].float() * 8, torch.tensor([6.0, 6.0, 6.0, 7.0]), atol=1e-2)
    assert torch.allclose(out[1, 0::2, 0].float() * 8, torch.tensor([3.0, 4.0, 5.0, 7.0]), atol=1e-2)
    inv = h.compute(TensorDict({"scan": torch.full((2, 360), float("inf"))}, [2]))
    assert (inv[:, -1] == 0).all() and (inv[:, -2] == 1).all()  # invalid: range channel 1.0, validity 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scan_maps_kernel_equals_torch_reference(seed):
    sg = ScanGrid(GRID, 360, 0.089)
    g = torch.Generator().manual_seed(seed)
    scan = torch.rand(8, 360, generator=g) * 9
    scan[scan > 7.5] = float("inf")
    scan[:, ::7] = torch.rand(8, 52, generator=g) * 0.3  # endpoints under and next to the robot
    # Exact, across implementations and CPUs: the cells come from the same float64 tables (beam cos / sin, cell
    # ranges) through IEEE *, /, - and floor only (no sqrt or library function on either side), so both
    # paths compare identical numbers with the cell boundaries and the freeing thresholds.
    for a, b in zip(sg.maps(scan, "numba"), sg.maps_torch(scan), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("name", sorted(OBSERVATIONS))
def test_compiled_and_torch_paths_give_the_same_observation(name):
    """Each transform's CPU path (numba kernels writing into one grid) against its torch path, on the scans
    and tracks of a short simulated rollout with pedestrians."""
    env = dugmr.make_env(num_envs=4, seed=3, tracks=True)
    td = env.reset()
    g = torch.Generator().manual_seed(0)
    fast = OBSERVATIONS[name](ObservationConfig(name=name, backend="numba"))
    ref = OBSERVATIONS[name](ObservationConfig(name=name, backend="torch"))
    tracked = 0
    for _ in range(40):
        td["action"] = torch.rand(4, 2, generator=g) * 2 - 1
        td = env.step(td)["next"]
        tracked += int(td["tracks", "valid"].sum())
        a, b = fast.compute(td), ref.compute(td)
        assert a.dtype == b.dtype == torch.float16 and a.shape == b.shape
        torch.testing.assert_close(a.float(), b.float(), atol=2e-3, rtol=0)  # float16 rounding of D_t
    assert tracked > 0
