"""Scan clustering: breakpoints, invalid returns, filters, centre estimate, torch == numba."""

from __future__ import annotations

import math

import pytest
import torch

from dugmr.perception import TrackerConfig, TrackerCore, tracker_config
from dugmr.perception import kernels as perception_kernels
from dugmr.perception.clustering import cluster_scan, valid_beams
from dugmr.perception.synthetic import scan_of

CFG = TrackerConfig()
WALLS = [(-6.0, -1.5, 6.0, -1.5), (-6.0, 1.5, 6.0, 1.5)]  # a 3 m corridor along x


def _clusters(scan: torch.Tensor):
    return cluster_scan(scan[None], CFG.clustering, CFG.range_max, CFG.max_clusters)


def test_pedestrian_kept_walls_dropped():
    scan = scan_of((0.0, 0.0, 0.0), circles=[(2.5, 0.4, 0.24)], segments=WALLS)
    c = _clusters(scan)
    assert int(c.valid.sum()) == 1
    # The fixed-radius circle fit recovers the centre of a pedestrian-sized circle.
    assert torch.linalg.vector_norm(c.centre[0, 0] - torch.tensor([2.5, 0.4], dtype=torch.float64)) < 0.01


def test_centre_fit_on_a_partial_view():
    # A small post in front hides half of the pedestrian: the centroid of the visible arc is far off, the
    # fixed-radius circle fit is not.
    scan = scan_of((0.0, 0.0, 0.0), circles=[(3.0, 0.0, 0.24), (1.5, 0.12, 0.1)])
    truth = torch.tensor([3.0, 0.0], dtype=torch.float64)
    raw_cfg = tracker_config({"clustering": {"fit_iters": 0}}).clustering
    for cfg, tol in ((CFG.clustering, 0.01), (raw_cfg, None)):
        c = cluster_scan(scan[None], cfg, CFG.range_max, CFG.max_clusters)
        err = torch.linalg.vector_norm(c.centre[0] - truth, dim=-1).masked_fill(~c.valid[0], math.inf).min()
        if tol is None:
            assert err > 0.08
        else:
            assert err < tol


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -1.0, 0.0, 100.0])
def test_invalid_returns_never_form_or_join_a_cluster(bad):
    scan = scan_of((0.0, 0.0, 0.0), circles=[(2.0, 0.0, 0.25)], segments=WALLS)
    scan[100:110] = bad
    scan[3] = bad  # inside the pedestrian
    c = _clusters(scan)
    invalid = ~valid_beams(scan[None].double(), CFG.range_max)[0]
    assert bool((c.labels[0][invalid] == -1).all())
    assert bool((c.labels[0][~invalid] >= 0).all())
    # One dropped beam inside the pedestrian is bridged: still one pedestrian cluster near (2, 0).
    assert int(c.valid.sum()) == 1
    assert torch.linalg.vector_norm(c.centre[0, 0] - torch.tensor([2.0, 0.0], dtype=torch.float64)) < 0.05


def test_two_invalid_beams_split_a_cluster():
    scan = scan_of((0.0, 0.0, 0.0), circles=[(1.0, 0.0, 0.25)])
    lab = _clusters(scan).labels[0]
    hit = torch.isfinite(scan).nonzero().flatten().tolist()
    assert len(set(lab[hit].tolist())) == 1
    scan[0] = scan[1] = float("nan")  # two beams in the middle of the pedestrian: beyond max_gap_beams = 1
    lab = _clusters(scan).labels[0]
    assert len(set(lab[torch.isfinite(scan)].tolist())) == 2


def test_cluster_across_beam_zero_stays_whole():
    # The pedestrian straddles beam 0 (straight ahead): beams 355..359 and 0..5.
    scan = scan_of((0.0, 0.0, 0.0), circles=[(2.0, 0.0, 0.25)])
    c = _clusters(scan)
    assert int(c.valid.sum()) == 1
    labels = c.labels[0][torch.isfinite(scan)]
    assert len(set(labels.tolist())) == 1


def test_all_invalid_and_single_return():
    scan = torch.full((360,), float("inf"))
    c = _clusters(scan)
    assert not c.valid.any() and bool((c.labels == -1).all())
    scan[7] = 2.0
    c = _clusters(scan)
    assert not c.valid.any()  # one return: fewer than min_points
    assert c.labels[0, 7] >= 0


def test_two_pedestrians_side_by_side_apart():
    scan = scan_of((0.0, 0.0, 0.0), circles=[(3.0, 0.35, 0.22), (3.0, -0.35, 0.22)])
    c = _clusters(scan)
    assert int(c.valid.sum()) == 2


def test_nearest_first_and_capacity():
    circles = [(1.0 + 0.9 * i * math.cos(0.6 * i), 0.9 * i * math.sin(0.6 * i), 0.22) for i in range(1, 7)]
    scan = scan_of((0.0, 0.0, 0.0), circles=circles)
    c = cluster_scan(scan[None], CFG.clustering, CFG.range_max, 3)
    assert c.valid.shape == (1, 3) and bool(c.valid.all())
    r = c.range[0]
    assert bool((r[1:] >= r[:-1]).all())


def test_straight_box_face_dropped_corner_kept_is_static_candidate():
    # A 0.6 m box face seen head on is straight: dropped. (A corner is a pedestrian-sized L and is kept;
    # the static map, not clustering, takes care of it.)
    face = [(2.0, -0.3, 2.0, 0.3)]
    c = _clusters(scan_of((0.0, 0.0, 0.0), segments=face))
    assert int(c.valid.sum()) == 0


def _edge_case_scans() -> torch.Tensor:
    """Scans that exercise the ring logic of the clustering kernel (starts, wrap-around, gaps)."""
    inf = float("inf")
    rows = [torch.full((360,), inf)]  # no valid return
    one = torch.full((360,), inf)
    one[7] = 2.0
    rows.append(one)  # a single return
    two = torch.full((360,), inf)
    two[359], two[0] = 2.0, 2.0
    rows.append(two)  # two returns either side of beam 0
    rows.append(torch.full((360,), 1.0))  # a ring with no break
    broken = torch.full((360,), 1.0)
    broken[200:203] = inf
    rows.append(broken)  # a ring with one break
    straddle = scan_of((0.0, 0.0, 0.0), circles=[(2.0, 0.0, 0.25)], segments=WALLS)
    rows.append(straddle)  # a pedestrian across beam 0, walls beside
    first_start = straddle.clone()
    first_start[350:360] = inf
    rows.append(first_start)  # the first valid beam starts a cluster (its predecessor is far)
    gappy = scan_of((0.0, 0.0, 0.0), circles=[(1.5, 0.1, 0.25), (2.5, -1.0, 0.22)], segments=WALLS)
    gappy[::7] = float("nan")  # single dropouts everywhere: bridged
    gappy[0] = gappy[1] = float("nan")  # two at the ring's seam: a break there
    rows.append(gappy)
    gen = torch.Generator().manual_seed(3)
    for _ in range(4):  # clutter: short clusters, dropouts, out-of-range returns
        r = 0.5 + 7.0 * torch.rand(360, generator=gen)
        r = torch.where(torch.rand(360, generator=gen) < 0.6, r.roll(1), r)  # runs of near-equal ranges
        r[torch.rand(360, generator=gen) < 0.1] = inf
        r[torch.rand(360, generator=gen) < 0.05] = float("nan")
        rows.append(r)
    return torch.stack(rows).to(torch.float32)


# The numba kernel and the torch reference do the same float64 operations, but not to the bit on every CPU:
# torch's elementwise sqrt (2.13, CPU) is not always correctly rounded (it returned 0.24137575468587755 for
# sqrt(0.058262254950176944), whose correctly rounded value, numba's, ends in ...57), and cos/sin and other
# library routines may differ by an ulp between builds and instruction sets. So continuous outputs agree to a few
# ulps of the coordinates, and discrete ones agree where no decision sits within rounding of its threshold.
EPS64 = torch.finfo(torch.float64).eps  # 2.2e-16
COORD_M = 10.0  # m, bounds every coordinate here: range_max (8 m) plus a pedestrian radius
# Centres: a few one-ulp differences (in the sqrt of |p_i - c| and the like) go through the centroid and the
# Gauss-Newton fit, whose sensitivity to relative input perturbations is ~1.7 x the 8 m scale in these scans
# (measured: perturbing every range by a relative 1e-13..1e-8 moves the centres by <= 1.7 x that x 8 m). Eight
# ulps of the largest coordinate bound that with margin: 8 * 2.2e-16 * 10 m = 1.8e-14 m (the difference seen on
# an AMD EPYC was 8.7e-18 m).
CENTRE_TOL = {"rtol": 8 * EPS64, "atol": 8 * EPS64 * COORD_M}
# The decisions (beam links, filters, nearest-first order, the fit's divergence test, static-map cells) are
# compared exactly only because these scans keep them far from their thresholds: a relative perturbation of
# 1e-9 (millions of ulps, far beyond any rounding difference between the backends) changes none of them.
PERTURBATION = 1e-9


def _ring_case_inputs() -> tuple[torch.Tensor, torch.Tensor]:
    scans = _edge_case_scans()
    odom = torch.zeros(scans.shape[0], 5)
    odom[:, 2] = torch.linspace(-3.0, 3.0, scans.shape[0])  # the static map stamps in rotated frames
    return scans, odom


def _torch_decisions(scans: torch.Tensor, odom: torch.Tensor) -> list[tuple[torch.Tensor, ...]]:
    """The torch reference's discrete outputs over three steps of the same scans: kept slots, static map."""
    ref = TrackerCore({"backend": "torch"})
    out = []
    for _ in range(3):
        ref.step(scans, odom)
        c = ref.last_clusters
        out.append((c["valid"].clone(), c["static_frac"].clone(), ref.state.smap.clone()))
    return out


def test_ring_edge_cases_keep_every_decision_clear_of_rounding():
    """The precondition of the exact comparisons below: the torch reference decides the same when every range
    and pose is perturbed by a relative PERTURBATION (random signs, float64)."""
    scans, odom = _ring_case_inputs()
    base = _torch_decisions(scans, odom)
    gen = torch.Generator().manual_seed(0)
    for _ in range(2):
        u = torch.rand(scans.shape, generator=gen, dtype=torch.float64) * 2 - 1
        w = torch.rand(odom.shape, generator=gen, dtype=torch.float64) * 2 - 1
        moved = _torch_decisions(scans.double() * (1 + PERTURBATION * u), odom.double() + PERTURBATION * w)
        for step, (a, b) in enumerate(zip(base, moved, strict=True)):
            for k, x, y in zip(("valid", "static_frac", "smap"), a, b, strict=True):
                assert torch.equal(x, y), (step, k)


@pytest.mark.skipif(not perception_kernels.AVAILABLE, reason="numba not installed")
def test_numba_clusters_equal_torch_on_ring_edge_cases():
    """The kernel walks the scan as a ring (starts, the cluster across beam 0, a ring with no break): the
    same clusters and static map as the torch reference (the decisions exactly, the centres to CENTRE_TOL)."""
    scans, odom = _ring_case_inputs()
    fast, ref = TrackerCore({"backend": "numba"}), TrackerCore({"backend": "torch"})
    for step in range(3):  # the same scans again: the static map's runs grow
        fast.step(scans, odom)
        ref.step(scans, odom)
        ca, cb = fast.last_clusters, ref.last_clusters
        # discrete: exact (test_ring_edge_cases_keep_every_decision_clear_of_rounding)
        assert torch.equal(ca["valid"], cb["valid"]), step
        assert bool(ca["valid"].any())
        assert torch.equal(fast.state.smap, ref.state.smap), step
        torch.testing.assert_close(ca["centre"], cb["centre"], **CENTRE_TOL, msg=f"step {step}")
        # a ratio of two counts (flagged / all returns) that agree exactly: one division each, correctly
        # rounded in both, so at most an ulp apart if one backend divided differently (e.g. by a reciprocal)
        torch.testing.assert_close(ca["static_frac"], cb["static_frac"], rtol=2 * EPS64, atol=0, msg=f"step {step}")


def _core_clusters(scan: torch.Tensor, backend: str) -> dict[str, torch.Tensor]:
    core = TrackerCore({"backend": backend})
    core.step(scan[None], torch.zeros(1, 5))
    return core.last_clusters


@pytest.mark.parametrize("spacing", [0.42, 0.48, 0.56])
@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_a_group_abreast_is_split_into_its_people(n, spacing, backend):
    # n people side by side, centres `spacing` apart (touching at 0.48, overlapping at 0.42): one cluster
    # too wide for a person, cut at its concave junctions into one cluster per person near each centre.
    if backend == "numba" and not perception_kernels.AVAILABLE:
        pytest.skip("numba not installed")
    gen = torch.Generator().manual_seed(n)
    # Overlapping bodies far away (a few noisy beams each) are beyond it: no test claims them.
    for rng_, bearing in ((2.5, 0.3), (5.0, -1.0))[: 1 if spacing < 0.48 else 2]:
        centres = []
        for i in range(n):
            off = (i - (n - 1) / 2) * spacing
            centres.append((rng_ * math.cos(bearing) - off * math.sin(bearing),
                            rng_ * math.sin(bearing) + off * math.cos(bearing)))
        scan = scan_of((0.0, 0.0, 0.0), circles=[(x, y, 0.24) for x, y in centres], noise_std=0.01, generator=gen)
        c = _core_clusters(scan, backend)
        assert int(c["valid"].sum()) == n, (rng_, int(c["valid"].sum()))
        got = c["centre"][0][c["valid"][0]]
        for x, y in centres:
            assert float(torch.linalg.vector_norm(got - torch.tensor([x, y], dtype=got.dtype), dim=-1).min()) < 0.12


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_one_wide_person_a_wall_and_a_box_are_not_split(backend):
    if backend == "numba" and not perception_kernels.AVAILABLE:
        pytest.skip("numba not installed")
    gen = torch.Generator().manual_seed(3)
    for _ in range(20):  # noise must not cut a single body's convex arc
        scan = scan_of((0.0, 0.0, 0.0), circles=[(1.2, 0.0, 0.28)], noise_std=0.02, generator=gen)
        assert int(_core_clusters(scan, backend)["valid"].sum()) == 1
    # a concave room corner seen from inside and a convex box corner: straight pieces, all rejected
    box = [(2.0, -0.5, 2.0, 0.5), (2.0, 0.5, 3.0, 0.5)]
    corner = [(3.0, -1.0, 3.0, 1.0), (3.0, 1.0, 1.0, 1.0)]
    for segs in (box, corner):
        scan = scan_of((0.0, 0.0, 0.0), segments=segs, noise_std=0.01, generator=gen)
        assert int(_core_clusters(scan, backend)["valid"].sum()) == 0, segs
