"""Ray casting and distances against analytic micro-scenes and a plain-Python reference loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dugmr.sim import geometry, kernels

BACKENDS = ["torch", pytest.param("numba", marks=pytest.mark.skipif(not kernels.AVAILABLE, reason="no numba"))]
R = 360  # beams: beam i points at i degrees


def scan(
    segs,
    circs=(),
    *,
    origin=(0.0, 0.0),
    heading=0.0,
    backend="torch",
    max_range=8.0,
    seg_mask=None,
    circ_mask=None,
    num_beams=R,
    dtype=torch.float64,
):
    """One-environment scan of a scene given as plain lists."""
    s = torch.tensor(segs, dtype=dtype).reshape(1, -1, 4)
    c = torch.tensor(circs, dtype=dtype).reshape(1, -1, 3)
    sm = torch.ones(1, s.shape[1], dtype=torch.bool) if seg_mask is None else torch.tensor([seg_mask])
    cm = torch.ones(1, c.shape[1], dtype=torch.bool) if circ_mask is None else torch.tensor([circ_mask])
    out = geometry.raycast(
        torch.tensor([origin], dtype=dtype),
        torch.tensor([heading], dtype=dtype),
        num_beams,
        s,
        sm,
        c,
        cm,
        max_range,
        backend=backend,
    )
    assert out.shape == (1, num_beams)
    return out[0].double()


WALL_X2 = [[2.0, -5.0, 2.0, 5.0]]


# --- analytic micro-scenes -------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_wall_ahead_reads_distance_over_cosine(backend):
    r = scan(WALL_X2, backend=backend)
    assert r[0].item() == 2.0
    for deg in list(range(0, 60)) + list(range(301, 360)):
        assert r[deg].item() == pytest.approx(2.0 / math.cos(math.radians(deg)), rel=1e-9), deg
    # Beyond atan(5/2) = 68.2 deg the wall ends; nothing lies behind the robot.
    assert torch.isinf(r[69:292]).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_circle_at_bearing_90(backend):
    r = scan([], [[0.0, 3.0, 0.5]], backend=backend)
    assert r[90].item() == pytest.approx(2.5, abs=1e-9)
    # Tangent half-angle asin(0.5/3) = 9.6 deg: beams 81..99 hit, 70 or 110 do not.
    assert torch.isfinite(r[81:100]).all()
    assert torch.isinf(r[:79]).all() and torch.isinf(r[102:]).all()
    # Chord geometry at 95 deg: t = 3 cos(a) - sqrt(0.25 - 9 sin(a)^2)
    a = math.radians(5)
    assert r[95].item() == pytest.approx(3 * math.cos(a) - math.sqrt(0.25 - 9 * math.sin(a) ** 2), rel=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_beyond_max_range_is_inf(backend):
    assert torch.isinf(scan([[9.0, -5.0, 9.0, 5.0]], backend=backend)).all()
    assert torch.isinf(scan([], [[0.0, 9.0, 0.5]], backend=backend)).all()
    r = scan([[7.9, -5.0, 7.9, 5.0]], backend=backend)
    assert r[0].item() == pytest.approx(7.9)
    assert torch.isinf(r[10]).item()  # 7.9 / cos(10 deg) = 8.02 > 8


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("k", [90, 37, 200])
def test_heading_rotates_scan(backend, k):
    scene = (WALL_X2 + [[-3.0, 1.0, -1.0, 4.0]], [[0.5, -2.0, 0.4]])
    base = scan(*scene, backend=backend)
    turned = scan(*scene, heading=math.radians(k), backend=backend)
    # beam i at heading k deg points where beam i + k pointed at heading 0
    torch.testing.assert_close(turned, torch.roll(base, -k), rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_heading_pi_over_2_wall_at_beam_270(backend):
    r = scan(WALL_X2, heading=math.pi / 2, backend=backend)
    assert r[270].item() == pytest.approx(2.0, abs=1e-9)
    assert torch.isinf(r[90]).item()


@pytest.mark.parametrize("backend", BACKENDS)
def test_padding_never_hit(backend):
    segs = [[1.0, -5.0, 1.0, 5.0]] + WALL_X2 + [[-1.0, -5.0, -1.0, 5.0]]
    circs = [[0.0, 1.0, 0.3], [0.0, 3.0, 0.5]]
    r = scan(segs, circs, seg_mask=[False, True, False], circ_mask=[False, True], backend=backend)
    assert r[0].item() == 2.0
    assert r[90].item() == pytest.approx(2.5, abs=1e-9)
    assert torch.isinf(r[180]).item()
    # all padding: nothing at all, even a circle around the origin
    r = scan(segs, circs + [[0.0, 0.0, 1.0]], seg_mask=[False] * 3, circ_mask=[False] * 3, backend=backend)
    assert torch.isinf(r).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_origin_inside_circle_reads_zero(backend):
    r = scan(WALL_X2, [[0.1, 0.0, 0.5]], backend=backend)
    assert (r == 0).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_float32_and_empty_scene(backend):
    r = scan(WALL_X2, backend=backend, dtype=torch.float32)
    assert r[0].item() == pytest.approx(2.0, abs=1e-6)
    none = torch.zeros(2, 0, dtype=torch.bool)
    e = geometry.raycast(
        torch.zeros(2, 2),
        torch.zeros(2),
        16,
        torch.zeros(2, 0, 4),
        none,
        torch.zeros(2, 0, 3),
        none,
        8.0,
        backend=backend,
    )
    assert e.shape == (2, 16) and torch.isinf(e).all()


# --- random scenes against a plain-Python reference ------------------------------------------------


def ref_raycast(origin, heading, num_beams, segs, seg_mask, circs, circ_mask, max_range):
    """Plain float64 loop: every beam against every primitive, solving o + t d = a + u e by Cramer's rule."""
    ox, oy = origin
    out = []
    for i in range(num_beams):
        ang = heading + 2.0 * math.pi * i / num_beams
        dx, dy = math.cos(ang), math.sin(ang)
        best = math.inf
        for (x1, y1, x2, y2), m in zip(segs, seg_mask, strict=True):
            if not m:
                continue
            ex, ey = x2 - x1, y2 - y1
            wx, wy = x1 - ox, y1 - oy
            # [dx -ex; dy -ey] [t u]^T = [wx wy]^T
            det = dx * (-ey) - (-ex) * dy
            if abs(det) < 1e-12:
                continue
            t = (wx * (-ey) - (-ex) * wy) / det
            u = (dx * wy - dy * wx) / det
            if t >= 0.0 and 0.0 <= u <= 1.0:
                best = min(best, t)
        for (cx, cy, rad), m in zip(circs, circ_mask, strict=True):
            if not m:
                continue
            fx, fy = ox - cx, oy - cy
            c = fx * fx + fy * fy - rad * rad
            if c <= 0.0:
                best = 0.0
                continue
            b = dx * fx + dy * fy
            disc = b * b - c
            if disc < 0.0:
                continue
            t = -b - math.sqrt(disc)
            if t >= 0.0:
                best = min(best, t)
        out.append(best if best <= max_range else math.inf)
    return out


def random_scene(seed, b=3, n_seg=20, n_circ=5):
    rng = np.random.default_rng(seed)
    p1 = rng.uniform(-7, 7, (b, n_seg, 2))
    p2 = p1 + rng.uniform(-4, 4, (b, n_seg, 2))
    segs = np.concatenate([p1, p2], -1)
    circs = np.concatenate([rng.uniform(-7, 7, (b, n_circ, 2)), rng.uniform(0.1, 0.8, (b, n_circ, 1))], -1)
    seg_mask = rng.random((b, n_seg)) < 0.85
    circ_mask = rng.random((b, n_circ)) < 0.85
    origin = rng.uniform(-3, 3, (b, 2))
    heading = rng.uniform(-10, 10, b)  # unwrapped headings too
    return origin, heading, segs, seg_mask, circs, circ_mask


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_scenes_match_python_loop(backend, seed):
    origin, heading, segs, seg_mask, circs, circ_mask = random_scene(seed)
    max_range = 6.0
    got = geometry.raycast(
        torch.from_numpy(origin),
        torch.from_numpy(heading),
        R,
        torch.from_numpy(segs),
        torch.from_numpy(seg_mask),
        torch.from_numpy(circs),
        torch.from_numpy(circ_mask),
        max_range,
        backend=backend,
    ).numpy()
    for b in range(origin.shape[0]):
        ref = np.array(ref_raycast(origin[b], heading[b], R, segs[b], seg_mask[b], circs[b], circ_mask[b], max_range))
        assert np.isfinite(ref).sum() > 50  # the scene is not trivially empty
        # float64 throughout: the paths differ by a few ulps (~1e-15 m at these ranges), so whether a beam hits
        # within max_range can differ only for a beam grazing a circle or a segment's end, or ending within
        # ~1e-15 m of max_range: a chance of order 1e-15 per beam on these random scenes. The ranges: 1e-9.
        np.testing.assert_array_equal(np.isfinite(got[b]), np.isfinite(ref))
        np.testing.assert_allclose(got[b], ref, rtol=1e-9, atol=1e-9)


@pytest.mark.skipif(not kernels.AVAILABLE, reason="no numba")
def test_numba_matches_torch_float32_batch():
    origin, heading, segs, seg_mask, circs, circ_mask = random_scene(11, b=8, n_seg=30, n_circ=8)
    args = [
        torch.from_numpy(a).float() if a.dtype != bool else torch.from_numpy(a)
        for a in (origin, heading, segs, seg_mask, circs, circ_mask)
    ]
    a = geometry.raycast(args[0], args[1], R, *args[2:], 8.0, backend="numba")
    t = geometry.raycast(args[0], args[1], R, *args[2:], 8.0, backend="torch")
    assert a.dtype == t.dtype == torch.float32
    fin = torch.isfinite(a) & torch.isfinite(t)
    assert (torch.isfinite(a) != torch.isfinite(t)).sum() <= 2  # grazing beams in float32
    torch.testing.assert_close(a[fin], t[fin], rtol=1e-4, atol=1e-4)


# --- distances ------------------------------------------------------------------------------------


def test_distance_to_segments_hand_values():
    pts = torch.tensor([[[0.0, 0.0], [1.0, 3.0]]])
    segs = torch.tensor(
        [
            [
                [1.0, -1.0, 1.0, 1.0],  # perpendicular foot inside
                [1.0, 1.0, 2.0, 1.0],  # closest is the endpoint (1, 1)
                [3.0, 4.0, 3.0, 4.0],  # degenerate: a point
                [0.0, 0.0, 5.0, 0.0],
            ]
        ]
    )  # point lies on it
    mask = torch.tensor([[True, True, True, False]])
    d = geometry.distance_to_segments(pts, segs, mask)
    assert d.shape == (1, 2, 4)
    exp = torch.tensor([[[1.0, math.sqrt(2), 5.0, math.inf], [2.0, 2.0, math.sqrt(5), math.inf]]])
    torch.testing.assert_close(d, exp)
    d = geometry.distance_to_segments(pts, segs, torch.ones(1, 4, dtype=torch.bool))
    assert d[0, 0, 3].item() == 0.0 and d[0, 1, 3].item() == 3.0


def test_distance_to_circles_hand_values():
    pts = torch.tensor([[[0.0, 0.0], [3.0, 0.0]]])
    circs = torch.tensor([[[3.0, 4.0, 1.0], [0.0, 0.0, 2.0], [9.0, 9.0, 1.0]]])
    mask = torch.tensor([[True, True, False]])
    d = geometry.distance_to_circles(pts, circs, mask)
    exp = torch.tensor([[[4.0, -2.0, math.inf], [3.0, 1.0, math.inf]]])
    torch.testing.assert_close(d, exp)


# --- wrap_angle -----------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_property(a):
    w = geometry.wrap_angle(torch.tensor([a], dtype=torch.float64)).item()
    # Closed interval here; the half-open boundary is checked (and currently fails) below.
    assert -math.pi <= w <= math.pi
    k = (a - w) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-9 * max(1.0, abs(a))
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


@pytest.mark.parametrize(
    "a,expected",
    [
        (0.0, 0.0),
        (math.pi, -math.pi),
        (-math.pi, -math.pi),
        (3 * math.pi, -math.pi),
        (1.5 * math.pi, -0.5 * math.pi),
        (-2.5 * math.pi, -0.5 * math.pi),
    ],
)
def test_wrap_angle_examples(a, expected):
    w = geometry.wrap_angle(torch.tensor([a], dtype=torch.float64)).item()
    assert w == pytest.approx(expected, abs=1e-12)
    assert w < math.pi


def test_wrap_angle_half_open_just_below_minus_pi():
    a = torch.tensor([math.nextafter(-math.pi, -math.inf)], dtype=torch.float64)
    assert geometry.wrap_angle(a).item() < math.pi
