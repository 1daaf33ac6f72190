"""Write the held-out clinical-logistics benchmark world: ``python scripts/make_clinical_world.py``.

The floor plan (walls, furnishings, pedestrian routes) is written out below by hand; the 30 start-goal
tasks are drawn deterministically (``--seed``, default 2026) from named places of the floor. The same 30
start-goal pairs are used in each of the three crowd densities (a paired design: a density's effect is not
confounded with task difficulty); each of the 90 tasks has its own seed.

Drawing. Attempt ``j`` draws, unconditionally and before any rule runs, a permutation of the places (its
first two name the start and goal places) and 2 + 2 uniforms for the jitter of start and goal in their
places' boxes from ``torch.Generator().manual_seed(seed)``, and 1 uniform for the start yaw's offset from a
stream of its own (``manual_seed(seed + 1)``). So attempt ``j`` proposes the same task whatever the rules
decide about earlier attempts: changing a rule changes which attempts are kept, never what a later attempt
proposes. An attempt is a candidate if (rules in this order)

1. its (start place, goal place) is not already a candidate's (only for the first 2000 attempts);
2. start and goal are >= ``MIN_CLEARANCE`` (0.45 m) from every wall, box edge and circle, and >=
   ``END_DISTANCE`` (0.9 m) from every route end (where pedestrians start and wait);
3. the start is *calm*: a robot standing still at the start keeps a surface clearance (centre distance
   minus pedestrian radius minus ``EnvConfig().robot.radius``) of >= ``CALM_CLEARANCE`` (0.3 m) from every
   pedestrian of the high density (all of them) at t = 0, 0.1, ..., 3.0 s (the simulator's steps), the
   pedestrians at their **scripted** positions (:func:`scripted_position`: stand at ``route[0]`` for the start
   delay, walk the route forth and back at ``speed``, pause ``wait`` s at each end and ``pauses[j]`` at
   waypoint j; the social-force model's reactions,
   acceleration and waypoint tolerance are ignored). Walls are covered by rule 2 (0.45 - 0.089 > 0.3 m).

Rules 1-3 are computed in plain Python floats (IEEE binary64 with + - * / and sqrt only, all correctly
rounded), so every machine computes the same bits; a value exactly at a bound (common: coordinates on a
1 cm grid, walls on a 5 cm grid) counts as too close (``TIE`` margin) rather than being left to rounding.
No rule runs the closed-loop simulator, so neither a rewrite of its dynamics or kernels nor a CPU's
last-bit differences can change the task list. The first ``2 * 30`` candidates go, in attempt order and
in batches, to the simulator's global planner (``backend='torch'``: the same ATen code on every machine, no
numba kernel; one thread), and the 30 kept are the first where

4. the planner reaches the goal from the start cell without crossing a blocked cell, and the planned path
   (start, the look-ahead points down the plan's pointers, goal; summed in Python floats) is 6-24 m long.

A planner value within a margin of a bound (1e-3 m for the lengths) stops the generator instead of
deciding (see ``decide``). The length and the yaw are computed in Python floats from the plan's discrete
pointers, so only a different plan could change them; a 1e-6 relative perturbation of the cost field
(about 10 float32 ulps) changes none of the 60 candidates' lengths or yaws (checked for seed 2026).
The start yaw is the planned path's initial direction plus the attempt's offset (+- 60 degrees), rounded.

Output: ``src/dugmr/worlds/clinical.yaml`` (committed; no training code reads it). ``--check`` regenerates
in memory and fails if the committed file differs (tests/test_benchmark_world.py runs it in the default suite).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict

from dugmr.sim.config import EnvConfig
from dugmr.sim.geometry import distance_to_circles, distance_to_segments
from dugmr.sim.planner import BLOCKED_COST, Planner, cell_costs, compose, cost_to_go_torch, next_hop
from dugmr.sim.worlds import FileWorld, WorldSpec

OUT = Path(__file__).resolve().parents[1] / "src" / "dugmr" / "worlds" / "clinical.yaml"

# --- floor plan (metres): 18 m x 16 m ---------------------------------------------------------------------
# Corridors: H1 main corridor y 7-9 (full width); V1 x 8-10 (full height), crossing H1 at the central
# junction; H2 service corridor y 2.5-4.1 from V1 to the east wall (T junction with V1); V2 x 16.2-18,
# y 4.1-7 joining H2 and H1 (a loop H1-V1-H2-V2). Rooms: patient rooms A (x 0-4) and B (x 4-8) south of
# H1; waiting area north-west; reception north-east of the junction with two offices east of it; a supply
# room between H1 and H2; a storage room south of H2.
WALLS: list[tuple[list[float], str]] = [
    ([0.0, 0.0, 18.0, 0.0], "outer south wall"),
    ([18.0, 0.0, 18.0, 16.0], "outer east wall"),
    ([18.0, 16.0, 0.0, 16.0], "outer north wall"),
    ([0.0, 16.0, 0.0, 0.0], "outer west wall"),
    # H1 south side: patient-room doors at x 1.5-2.5 and 5.5-6.5, supply-room door at x 13.5-14.5, V2 open
    ([0.0, 7.0, 1.5, 7.0], "H1 south wall (room A)"),
    ([2.5, 7.0, 5.5, 7.0], "H1 south wall (rooms A/B)"),
    ([6.5, 7.0, 8.0, 7.0], "H1 south wall (room B)"),
    ([10.0, 7.0, 13.5, 7.0], "H1 south wall (supply room)"),
    ([14.5, 7.0, 16.2, 7.0], "H1 south wall (supply room)"),
    # H1 north side: waiting area open at x 2.5-6.0, reception open at x 11-14, offices closed
    ([0.0, 9.0, 2.5, 9.0], "H1 north wall (waiting area)"),
    ([6.0, 9.0, 8.0, 9.0], "H1 north wall (waiting area)"),
    ([10.0, 9.0, 11.0, 9.0], "H1 north wall (reception corner)"),
    ([14.0, 9.0, 18.0, 9.0], "H1 north wall (office 1)"),
    # V1 west side: door to room B at y 2-3, waiting-area door at y 12-13
    ([8.0, 0.0, 8.0, 2.0], "V1 west wall (room B)"),
    ([8.0, 3.0, 8.0, 7.0], "V1 west wall (room B)"),
    ([8.0, 9.0, 8.0, 12.0], "V1 west wall (waiting area)"),
    ([8.0, 13.0, 8.0, 16.0], "V1 west wall (waiting area)"),
    # V1 east side: storage, H2 opening at y 2.5-4.1, supply room; reception open at y 11-14
    ([10.0, 0.0, 10.0, 2.5], "V1 east wall (storage)"),
    ([10.0, 4.1, 10.0, 7.0], "V1 east wall (supply room)"),
    ([10.0, 9.0, 10.0, 11.0], "V1 east wall (reception corner)"),
    ([10.0, 14.0, 10.0, 16.0], "V1 east wall (reception)"),
    # patient rooms A | B
    ([4.0, 0.0, 4.0, 7.0], "wall between rooms A and B"),
    # H2 service corridor: storage door at x 12-13 (south), supply-room door at x 11.5-12.5 (north)
    ([10.0, 2.5, 12.0, 2.5], "H2 south wall (storage)"),
    ([13.0, 2.5, 18.0, 2.5], "H2 south wall (storage)"),
    ([10.0, 4.1, 11.5, 4.1], "H2 north wall (supply room)"),
    ([12.5, 4.1, 16.2, 4.1], "H2 north wall (supply room)"),
    ([16.2, 4.1, 16.2, 7.0], "supply room east wall / V2 west wall"),
    # offices east of the reception: doors at y 10.5-11.5 (office 1) and 13.5-14.5 (office 2)
    ([14.0, 9.0, 14.0, 10.5], "office wall"),
    ([14.0, 11.5, 14.0, 13.5], "office wall"),
    ([14.0, 14.5, 14.0, 16.0], "office wall"),
    ([14.0, 12.5, 18.0, 12.5], "wall between offices 1 and 2"),
]

BOXES: list[tuple[list[float], list[float], float, str]] = [
    # corridors
    ([4.0, 7.4], [1.9, 0.8], 0.0, "bed parked in H1 (leaves 1.2 m)"),
    ([15.5, 7.3], [0.8, 0.5], 0.0, "linen cart in H1"),
    ([8.35, 5.0], [0.5, 0.9], 0.0, "wheelchair in V1 (leaves 1.4 m)"),
    ([14.5, 2.8], [0.6, 0.6], 0.0, "cabinet in H2 (narrow passage, 1.0 m)"),
    ([16.8, 2.75], [0.9, 0.45], 0.0, "supply cart in H2"),
    # patient room A
    ([0.5, 3.0], [0.9, 2.0], 0.0, "bed, room A"),
    ([0.35, 4.5], [0.5, 0.5], 0.0, "bedside cabinet, room A"),
    ([3.3, 5.8], [0.5, 0.8], 0.0, "medication cart, room A"),
    # patient room B
    ([4.5, 3.0], [0.9, 2.0], 0.0, "bed 1, room B"),
    ([7.45, 4.8], [0.9, 2.0], 0.0, "bed 2, room B"),
    # waiting area
    ([2.0, 11.0], [2.4, 0.5], 0.0, "bench, waiting area"),
    ([2.0, 13.0], [2.4, 0.5], 0.0, "bench, waiting area"),
    ([5.8, 13.0], [2.4, 0.5], 0.0, "bench, waiting area"),
    ([4.0, 15.6], [1.2, 0.7], 0.0, "vending machine"),
    # reception and offices
    ([12.5, 12.5], [0.7, 2.6], 0.0, "reception desk"),
    ([16.8, 10.2], [1.4, 0.7], 0.0, "desk, office 1"),
    ([17.7, 12.0], [0.5, 0.8], 0.0, "filing cabinet, office 1"),
    ([16.5, 15.3], [1.6, 0.7], 0.0, "desk, office 2"),
    # supply and storage rooms
    ([11.5, 6.7], [2.4, 0.5], 0.0, "shelves, supply room"),
    ([15.5, 5.5], [0.5, 2.0], 0.0, "shelves, supply room"),
    ([13.0, 5.0], [0.8, 0.5], 0.0, "cart, supply room"),
    ([11.0, 0.5], [1.6, 0.8], 0.0, "pallet, storage"),
    ([15.0, 0.4], [3.0, 0.6], 0.0, "shelves, storage"),
    ([17.0, 1.6], [0.6, 0.9], 0.0, "cart, storage"),
]

CIRCLES: list[tuple[list[float], str]] = [
    ([2.0, 1.0, 0.25], "chair, room A"),
    ([6.0, 1.0, 0.25], "chair, room B"),
    ([5.3, 4.4, 0.12], "IV pole, room B"),
    ([5.5, 11.0, 0.35], "round table, waiting area"),
    ([0.4, 15.6, 0.25], "plant, waiting area"),
    ([7.6, 15.6, 0.25], "plant, waiting area"),
    ([8.3, 15.7, 0.2], "plant, V1 north end"),
    ([10.4, 15.6, 0.25], "plant, reception"),
    ([11.0, 15.4, 0.25], "chair, reception"),
    ([11.7, 15.4, 0.25], "chair, reception"),
    ([16.8, 11.0, 0.22], "chair, office 1"),
    ([16.5, 14.5, 0.22], "chair, office 2"),
    ([14.4, 15.6, 0.2], "plant, office 2"),
]

LOW, MED, HIGH = ["low", "medium", "high"], ["medium", "high"], ["high"]


@dataclass
class Walker:
    """One scripted pedestrian of the floor (the world-file fields of docs/worlds.md)."""

    route: list[list[float]]  # walked forth and back from its first waypoint
    speed: float  # m/s
    radius: float  # m
    wait: float  # s paused at each route end
    groups: list[str]  # the densities it is present in
    note: str
    pauses: list[float] | None = None  # s paused on reaching each waypoint (ends: 0, they pause `wait`)
    start_delay: float = 0.0  # s standing at route[0] before walking
    walking_group: str = ""  # members walk side by side on offset routes (see offset_route)


def offset_route(route: list[list[float]], d: float) -> list[list[float]]:
    """``route`` shifted ``d`` m to the left of its walking direction (mitred corners): a group member's
    route beside its leader's (Moussaid et al. 2010 observe groups walking abreast at low density)."""
    out = []
    for j, q in enumerate(route):
        dirs = []
        for a, b in ((route[max(j - 1, 0)], q), (q, route[min(j + 1, len(route) - 1)])):
            n = math.hypot(b[0] - a[0], b[1] - a[1])
            if n > 0:
                dirs.append(((b[0] - a[0]) / n, (b[1] - a[1]) / n))
        nx = sum(-v[1] for v in dirs) / len(dirs)
        ny = sum(v[0] for v in dirs) / len(dirs)
        scale = d / (nx * nx + ny * ny)  # the mitre: the offset is d from both legs
        out.append([round(q[0] + scale * nx, 3), round(q[1] + scale * ny, 3)])
    return out


def _party(
    route: list[list[float]],
    offsets: list[float],
    speed: float,
    radii: list[float],
    wait: float,
    groups: list[str],
    label: str,
    note: str,
    start_delay: float = 0.0,
) -> list[Walker]:
    """A walking group: member i on ``route`` shifted ``offsets[i]`` m to its left (centre to centre; 0 = on
    the route), all at one speed, pausing and starting together."""
    return [
        Walker(
            offset_route(route, o) if o else route,
            speed,
            r,
            wait,
            groups,
            f"{note} ({i + 1}/{len(radii)})",
            start_delay=start_delay,
            walking_group=label,
        )
        for i, (o, r) in enumerate(zip(offsets, radii, strict=True))
    ]


PEDESTRIANS: list[Walker] = [
    # low: 5 (also present in medium and high)
    Walker([[0.8, 8.3], [17.4, 8.3]], 0.9, 0.25, 2.0, LOW, "walks the main corridor H1"),
    Walker([[9.0, 0.6], [9.0, 15.4]], 0.8, 0.25, 3.0, LOW, "walks V1, crossing the central junction", start_delay=4.0),
    Walker(
        [[0.8, 12.0], [3.6, 12.0], [4.2, 9.6], [4.2, 8.3]],
        0.6,
        0.22,
        15.0,
        LOW,
        "waits in the waiting area, then crosses into H1, stopping at the corridor's edge",
        pauses=[0.0, 0.0, 3.0, 0.0],
    ),
    Walker([[11.8, 8.0], [11.6, 12.5]], 0.7, 0.24, 8.0, LOW, "from H1 to the reception desk, waits there"),
    Walker(
        [[16.0, 11.8], [14.6, 11.0], [13.4, 11.0], [13.4, 8.2], [12.0, 8.2]],
        0.8,
        0.23,
        4.0,
        LOW,
        "office 1 -> reception -> H1, stopping at the desk",
        pauses=[0.0, 0.0, 3.0, 0.0, 0.0],
    ),
    # medium: +6
    *_party(
        [[17.2, 7.9], [6.0, 7.9]],
        [0.0, -0.55],
        1.0,
        [0.24, 0.23],
        1.0,
        MED,
        "visitors",
        "two visitors walking H1 briskly, side by side",
        start_delay=2.0,
    ),
    Walker(
        [[9.2, 15.0], [9.2, 12.5], [7.3, 12.4], [5.0, 12.0]],
        0.7,
        0.25,
        10.0,
        MED,
        "V1 -> waiting area, waits",
        pauses=[0.0, 2.0, 0.0, 0.0],
    ),
    Walker(
        [[2.0, 5.5], [2.0, 8.5], [6.0, 8.5], [6.0, 5.5]],
        0.8,
        0.22,
        4.0,
        MED,
        "nurse: room A -> H1 -> room B, pausing at each door",
        pauses=[0.0, 2.0, 2.0, 0.0],
    ),
    Walker([[11.0, 3.5], [17.1, 3.5], [17.1, 7.9], [12.0, 7.9]], 0.8, 0.24, 2.0, MED, "porter: H2 -> V2 -> H1"),
    Walker([[11.4, 12.8], [10.8, 12.8]], 0.3, 0.25, 20.0, MED, "queues at the reception (mostly standing)"),
    # high: +7
    Walker([[1.0, 8.5], [17.4, 8.5]], 1.2, 0.24, 0.5, HIGH, "hurried walker in H1", start_delay=6.0),
    *_party(
        [[14.0, 8.0], [6.5, 8.0]],
        [0.0, 0.45, -0.45],
        0.9,
        [0.23, 0.22, 0.24],
        1.0,
        HIGH,
        "family",
        "a family of three walking abreast in H1 (three abreast leave no room to pass in its 2 m)",
    ),
    Walker(
        [[0.8, 12.0], [6.8, 12.0], [7.4, 12.5], [8.9, 12.5], [8.9, 10.0]], 0.7, 0.22, 6.0, HIGH, "waiting area -> V1"
    ),
    Walker(
        [[16.0, 13.6], [14.6, 14.0], [13.4, 14.0], [12.5, 14.4], [10.6, 13.2], [9.0, 13.2]],
        0.8,
        0.23,
        5.0,
        HIGH,
        "office 2 -> reception -> V1, stopping at the desk",
        pauses=[0.0, 0.0, 0.0, 4.0, 0.0, 0.0],
    ),
    Walker([[6.5, 1.8], [6.5, 6.2]], 0.4, 0.25, 5.0, HIGH, "patient walking in room B"),
    Walker(
        [[12.5, 1.5], [12.5, 3.3], [12.0, 3.3], [12.0, 5.6]],
        0.7,
        0.23,
        3.0,
        HIGH,
        "storage -> across H2 -> supply room",
        start_delay=3.0,
    ),
]

DENSITIES = {
    "low": "5 pedestrians: corridor walkers, a waiting visitor, reception and office traffic",
    "medium": "11 pedestrians: + two visitors walking together, a nurse between rooms, a porter loop, a reception "
    "queue",
    "high": "19 pedestrians: + a hurried walker, a family of three abreast in H1, cross traffic from offices, "
    "storage and rooms",
}

# Places tasks start and end at (centre, half-extent of the jitter box), by area.
PLACES: dict[str, tuple[list[float], list[float]]] = {
    "room A": ([2.4, 3.5], [0.6, 1.2]),
    "room B": ([5.6, 2.5], [0.4, 0.6]),
    "H1 west": ([2.0, 7.7], [0.3, 0.2]),
    "H1 centre-west": ([6.8, 8.0], [0.6, 0.4]),
    "H1 east": ([16.2, 8.4], [0.2, 0.2]),
    "junction": ([9.0, 8.0], [0.3, 0.3]),
    "V1 south": ([9.0, 1.2], [0.3, 0.5]),
    "V1 north": ([9.0, 14.6], [0.3, 0.6]),
    "waiting area": ([4.5, 10.0], [1.5, 0.4]),
    "waiting corner": ([6.8, 14.3], [0.5, 0.5]),
    "reception": ([11.2, 11.5], [0.4, 1.0]),
    "behind reception": ([13.4, 12.5], [0.2, 0.8]),
    "office 1": ([15.5, 11.3], [0.6, 0.4]),
    "office 2": ([15.2, 13.6], [0.6, 0.3]),
    "supply room": ([14.0, 5.6], [0.8, 0.6]),
    "H2": ([11.5, 3.3], [1.0, 0.3]),
    "V2": ([17.1, 5.5], [0.3, 0.8]),
    "storage": ([13.5, 1.5], [1.0, 0.3]),
}

TASKS_PER_DENSITY = 30
MIN_CLEARANCE = 0.45  # m, start and goal keep this far from walls, furniture and circles
END_DISTANCE = 0.9  # m, start and goal keep this far from route ends (where pedestrians start and wait)
CALM_STEPS, CALM_CLEARANCE = 30, 0.3  # a robot standing at the start keeps 0.3 m for 3 s (high density)
CALM_DENSITY = "high"
PATH_RANGE = (6.0, 24.0)  # m, planned path length (24 m at 0.22 m/s is 109 s of the 200 s timeout)
TIE = 1e-9  # m, rules 2-3: a distance within TIE of its bound counts as too close (exact ties are common)
# Margins of the planner values (rule 4), see decide(): far above float32 noise in the cost-to-go (~1e-5 of
# values <= ~1e2), and no kept value comes near them (reachable starts read <= 160, the nearest length is
# 0.09 m from a bound), so a last bit can neither flip a decision silently nor stop the generator today.
REACH_MARGIN = 1.0  # cost units around BLOCKED_COST (Planner.reachable: start cost-to-go < BLOCKED_COST)
PATH_MARGIN = 1e-3  # m around 6 m and 24 m
YAW_DECIMALS = 3
PLAN_CHUNK = 36  # candidates planned per batch (most pass rule 4: usually one batch)


def world_dict(tasks: list[dict]) -> dict:
    return {
        "name": "clinical",
        "description": "held-out clinical-logistics floor, 18 m x 16 m (scripts/make_clinical_world.py)",
        "densities": {
            k: {"pedestrians": sum(k in p.groups for p in PEDESTRIANS), "description": v} for k, v in DENSITIES.items()
        },
        "segments": [w for w, _ in WALLS],
        "boxes": [{"center": c, "size": s, "yaw": y} for c, s, y, _ in BOXES],
        "circles": [c for c, _ in CIRCLES],
        "pedestrians": [walker_fields(p) for p in PEDESTRIANS],
        "tasks": tasks,
    }


# --- rules 2-3 in plain Python floats (the same bits on every machine) --------------------------------


def box_edges(center: list[float], size: list[float], yaw: float) -> list[list[float]]:
    """The 4 edges [x1, y1, x2, y2] of a box (corners in WorldSpec's order; exact for yaw 0, as here)."""
    c, s = (1.0, 0.0) if yaw == 0.0 else (math.cos(yaw), math.sin(yaw))
    hx, hy = size[0] / 2, size[1] / 2
    corners = [
        (center[0] + c * lx - s * ly, center[1] + s * lx + c * ly)
        for lx, ly in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
    ]
    return [[*corners[i], *corners[(i + 1) % 4]] for i in range(4)]


SEGMENTS = [w for w, _ in WALLS] + [e for c, s, y, _ in BOXES for e in box_edges(c, s, y)]


def point_segment_distance(p: tuple[float, float], seg: list[float]) -> float:
    x1, y1, x2, y2 = seg
    ex, ey = x2 - x1, y2 - y1
    u = min(1.0, max(0.0, ((p[0] - x1) * ex + (p[1] - y1) * ey) / (ex * ex + ey * ey)))
    dx, dy = p[0] - (x1 + u * ex), p[1] - (y1 + u * ey)
    return math.sqrt(dx * dx + dy * dy)


def geometry_clearance(p: tuple[float, float]) -> float:
    """Distance from ``p`` to the nearest wall, box edge or circle surface."""
    d = min(point_segment_distance(p, s) for s in SEGMENTS)
    for (cx, cy, r), _ in CIRCLES:
        d = min(d, math.sqrt((p[0] - cx) ** 2 + (p[1] - cy) ** 2) - r)
    return d


def walker_fields(p: Walker) -> dict:
    """The world-file mapping of one pedestrian (optional fields only when set)."""
    out: dict = {"route": p.route, "speed": p.speed, "radius": p.radius, "wait": p.wait, "group": p.groups}
    if p.pauses is not None:
        out["pauses"] = p.pauses
    if p.start_delay:
        out["start_delay"] = p.start_delay
    if p.walking_group:
        out["walking_group"] = p.walking_group
    return out


def scripted_position(p: Walker, t: float) -> tuple[float, float]:
    """Where a scripted pedestrian is at time ``t`` >= 0: it stands at ``route[0]`` for ``start_delay`` s, walks
    the route to its end at ``speed`` (pausing ``pauses[j]`` s at waypoint j), waits ``wait`` s, walks back the
    same way, waits ``wait`` s at ``route[0]``, and so on (instant speed changes)."""
    route, speed = p.route, p.speed
    pauses = p.pauses or [0.0] * len(route)
    # One cycle as (duration s, position at its start as distance along the route, speed along it: +1/-1/0).
    legs = [math.sqrt((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) for a, b in zip(route[:-1], route[1:], strict=True)]
    pieces: list[tuple[float, float, int]] = []
    at = 0.0
    for j, leg in enumerate(legs):  # forth
        pieces.append((leg / speed, at, 1))
        at += leg
        pieces.append((p.wait if j == len(legs) - 1 else pauses[j + 1], at, 0))
    for j in range(len(legs) - 1, -1, -1):  # back
        pieces.append((legs[j] / speed, at, -1))
        at -= legs[j]
        pieces.append((p.wait if j == 0 else pauses[j], at, 0))
    cycle = sum(d for d, _, _ in pieces)
    tau = t - p.start_delay
    s = 0.0
    if tau > 0:
        tau = tau % cycle
        for dur, s0, sign in pieces:
            if tau <= dur:
                s = s0 + sign * speed * tau
                break
            tau -= dur
    for a, b, leg in zip(route[:-1], route[1:], legs, strict=True):
        if s <= leg:
            u = s / leg
            return a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])
        s -= leg
    return route[-1][0], route[-1][1]


def calm_clearance(start: tuple[float, float], robot_radius: float, dt: float) -> float:
    """Rule 3: smallest surface clearance of a robot standing at ``start`` from the scripted pedestrians of
    ``CALM_DENSITY`` over the first ``CALM_STEPS`` steps (t = k dt, k = 0..CALM_STEPS)."""
    worst = math.inf
    for p in PEDESTRIANS:
        if CALM_DENSITY not in p.groups:
            continue
        for k in range(CALM_STEPS + 1):
            x, y = scripted_position(p, k * dt)
            d = math.sqrt((x - start[0]) ** 2 + (y - start[1]) ** 2) - p.radius - robot_radius
            worst = min(worst, d)
    return worst


ROUTE_ENDS = [p.route[0] for p in PEDESTRIANS] + [p.route[-1] for p in PEDESTRIANS]


def end_distance(p: tuple[float, float]) -> float:
    return min(math.sqrt((p[0] - e[0]) ** 2 + (p[1] - e[1]) ** 2) for e in ROUTE_ENDS)


# --- rule 4: the simulator's planner (torch backend) ---------------------------------------------------


def decide(value: float, lo: float, hi: float, margin: float, what: str) -> bool:
    """``lo <= value <= hi``, refusing to decide when ``value`` is within ``margin`` of a bound.

    Rejecting such values would only move the bound; refusing makes a machine-dependent file impossible: two
    machines whose values differ by less than ``margin`` either decide alike or one of them stops here (and
    the seed or the floor plan has to change). With seed 2026 the nearest planned length is 0.09 m from a
    bound, so this does not fire today.
    """
    for bound in (lo, hi):
        if math.isfinite(bound) and abs(value - bound) < margin:
            raise RuntimeError(f"{what} = {value!r} is within {margin} of the bound {bound}: undecidable")
    return lo <= value <= hi


def geometry_distance(spec: WorldSpec, pts: torch.Tensor) -> torch.Tensor:
    """Distance [N] from points [N, 2] to the nearest wall, box edge or circle (torch; for route checks)."""
    d = distance_to_segments(pts[None], spec.segments[None], torch.ones(1, len(spec.segments), dtype=torch.bool))
    d = d.amin(-1)[0]
    if len(spec.circles):
        dc = distance_to_circles(pts[None], spec.circles[None], torch.ones(1, len(spec.circles), dtype=torch.bool))
        d = torch.minimum(d, dc.amin(-1)[0])
    return d


def route_clearance(spec: WorldSpec, route: torch.Tensor, step: float = 0.05) -> float:
    """Smallest geometry distance along a pedestrian route's legs (sampled every ``step`` m)."""
    pts = []
    for a, b in zip(route[:-1], route[1:], strict=True):
        n = max(2, int(math.ceil(float(torch.linalg.vector_norm(b - a)) / step)) + 1)
        t = torch.linspace(0, 1, n)[:, None]
        pts.append(a + t * (b - a))
    return float(geometry_distance(spec, torch.cat(pts)).min())


class Plans:
    """The planner's tables for candidate tasks, built as the env's reset builds them (torch backend), and
    the values rule 4 and the yaw read from them, in Python floats."""

    def __init__(self, cfg: EnvConfig, draft: list[dict]) -> None:
        world = FileWorld(cfg, WorldSpec.from_dict(world_dict(draft), where="clinical"))
        k = len(draft)
        s = world.sample(k, torch.Generator().manual_seed(0), task_id=torch.arange(k))
        self.planner = Planner(cfg.planner, backend="torch")
        tables = self.build(s)
        rows, cols = cfg.planner.size
        self.cols, self.cells, self.res = cols, rows * cols, cfg.planner.resolution
        self.origin = s["origin"].tolist()
        self.start, self.goal = s["start"][:, :2].tolist(), s["goal"].tolist()  # float32 values, as the env's
        sr, sc = self.planner.cell_of(s["start"][:, :2], s["origin"])
        gr, gc = self.planner.cell_of(s["goal"], s["origin"])
        self.start_cell, self.goal_cell = (sr * cols + sc).tolist(), (gr * cols + gc).tolist()
        self.look = tables["plan_lookahead"]
        self.start_dist = tables["plan_dist"].gather(1, (sr * cols + sc)[:, None])[:, 0].tolist()

    def build(self, s: TensorDict) -> dict[str, torch.Tensor]:
        """Planner.build's torch path, the cell costs computed once: they depend only on the geometry and the
        origin, which all candidates share (Planner.build would repeat them per world: ~95% of its time)."""
        assert all(bool((s[key] == s[key][:1]).all()) for key in ("origin", "segments", "circles"))
        cost = cell_costs(
            {key: s[key][:1] for key in ("origin", "segments", "seg_mask", "circles", "circ_mask")}, self.planner.cfg
        )
        cost = cost.expand(s.batch_size[0], -1, -1).contiguous()
        gr, gc = self.planner.cell_of(s["goal"], s["origin"])
        dist = cost_to_go_torch(cost, torch.stack([gr, gc], dim=-1))
        look = compose(next_hop(dist, cost), self.planner.hops)
        return {"plan_lookahead": look, "plan_dist": dist.reshape(s.batch_size[0], -1)}

    def reachable(self, i: int) -> bool:
        return decide(self.start_dist[i], -math.inf, BLOCKED_COST, REACH_MARGIN, f"candidate {i} start cost-to-go")

    def _centre(self, i: int, flat: int) -> tuple[float, float]:
        ox, oy = self.origin[i]
        return ox + (flat % self.cols + 0.5) * self.res, oy + (flat // self.cols + 0.5) * self.res

    def path_length(self, i: int) -> float:
        """Start, the look-ahead points down the pointers from the start cell, goal: the polyline's length."""
        look = self.look[i].tolist()
        cell, goal = self.start_cell[i], self.goal_cell[i]
        length, prev = 0.0, tuple(self.start[i])
        for _ in range(self.cells):
            nxt = look[cell]
            p = self._centre(i, nxt)
            length += math.sqrt((p[0] - prev[0]) ** 2 + (p[1] - prev[1]) ** 2)
            prev = p
            if nxt == goal or nxt == cell:
                break
            cell = nxt
        g = self.goal[i]
        return length + math.sqrt((g[0] - prev[0]) ** 2 + (g[1] - prev[1]) ** 2)

    def first_heading(self, i: int) -> float:
        """Direction from the start to its local goal (Planner.local_goal's rule)."""
        cell, goal = self.start_cell[i], self.goal_cell[i]
        target = int(self.look[i, cell])
        lg = self.goal[i] if target == goal or cell == goal else self._centre(i, target)
        return math.atan2(lg[1] - self.start[i][1], lg[0] - self.start[i][0])


def round_yaw(yaw: float) -> float:
    """``yaw`` wrapped to [-pi, pi] (an exact IEEE remainder) and rounded; the only libm call on the way is
    atan2, whose last bit may differ between C libraries: refuse a value that close to a rounding boundary."""
    yaw = math.remainder(yaw, math.tau)
    scaled = yaw * 10**YAW_DECIMALS
    if abs(scaled - math.floor(scaled) - 0.5) < 1e-6:
        raise RuntimeError(f"yaw {yaw!r} is within 1e-9 rad of a rounding boundary: undecidable")
    return round(yaw, YAW_DECIMALS)


def draw_candidates(seed: int, cfg: EnvConfig, count: int) -> list[dict]:
    """The first ``count`` attempts that pass rules 1-3 (see the module docstring)."""
    gen = torch.Generator().manual_seed(seed)  # places and jitter (the earlier generator's draws, now every time)
    gen_yaw = torch.Generator().manual_seed(seed + 1)  # yaw offsets: a stream of their own, one per attempt
    names = list(PLACES)
    out: list[dict] = []
    used: set[tuple[str, str]] = set()
    attempts = 0
    while len(out) < count:
        attempts += 1
        if attempts > 5000:
            raise RuntimeError(f"only {len(out)} candidates found")
        # every draw of the attempt first, unconditionally
        a, b = torch.randperm(len(names), generator=gen)[:2].tolist()
        u = (torch.rand(4, generator=gen) * 2 - 1).tolist()
        yaw_offset = (float(torch.rand(1, generator=gen_yaw)) * 2 - 1) * math.pi / 3
        pts = []
        for n, (ux, uy) in ((names[a], u[0:2]), (names[b], u[2:4])):
            c, h = PLACES[n]
            pts.append((round(c[0] + h[0] * ux, 2), round(c[1] + h[1] * uy, 2)))
        # rule 1
        if (names[a], names[b]) in used and attempts < 2000:
            continue
        # rule 2
        if min(geometry_clearance(p) for p in pts) < MIN_CLEARANCE + TIE:
            continue
        if min(end_distance(p) for p in pts) < END_DISTANCE + TIE:
            continue
        # rule 3
        if calm_clearance(pts[0], cfg.robot.radius, cfg.dt) < CALM_CLEARANCE + TIE:
            continue
        out.append({"start": pts[0], "goal": pts[1], "yaw_offset": yaw_offset, "attempt": attempts})
        used.add((names[a], names[b]))
    return out


def make_tasks(seed: int, cfg: EnvConfig, candidates: int, want: int = TASKS_PER_DENSITY) -> list[dict]:
    """The first ``want`` candidates (rules 1-3) that pass rule 4, in attempt order, with their yaw and
    planned path length. Planned in chunks until enough pass: a world's tables do not depend on the other
    worlds of its batch, and the relaxation's time grows with the batch."""
    cands = draw_candidates(seed, cfg, candidates)
    tasks: list[dict] = []
    for lo in range(0, len(cands), PLAN_CHUNK):
        chunk = cands[lo : lo + PLAN_CHUNK]
        draft = [{"start": [*c["start"], 0.0], "goal": list(c["goal"]), "group": "high"} for c in chunk]
        plans = Plans(cfg, draft)
        for i, c in enumerate(chunk):
            if not plans.reachable(i):
                continue
            length = plans.path_length(i)
            if not decide(length, *PATH_RANGE, PATH_MARGIN, f"candidate {lo + i} planned path length"):
                continue
            yaw = round_yaw(plans.first_heading(i) + c["yaw_offset"])
            tasks.append({"start": [*c["start"], yaw], "goal": list(c["goal"]), "_len": length, "_cand": lo + i})
            if len(tasks) == want:
                return tasks
    return tasks


def render_yaml(tasks: list[dict], seed: int) -> str:
    """The world file with comments (flow-style lines, one item per line)."""

    def f(x: float) -> str:
        return repr(round(float(x), 3))

    def lst(v: list) -> str:
        return "[" + ", ".join(lst(x) if isinstance(x, list) else f(x) for x in v) + "]"

    lines = [
        "# Held-out clinical-logistics benchmark world (docs/benchmark.md), world-file format of docs/worlds.md.",
        f"# GENERATED by scripts/make_clinical_world.py --seed {seed}; edit the script, not this file.",
        "# No training code reads this file: training uses the procedural corridors.",
        "name: clinical",
        "description: held-out clinical-logistics floor, 18 m x 16 m (corridors H1, V1, H2, V2; patient rooms,",
        "  waiting area, reception, two offices, supply and storage rooms; 3 crowd densities x 30 tasks)",
        "densities:                     # a pedestrian's group lists the densities it is present in",
    ]
    for k, v in DENSITIES.items():
        n = sum(k in p.groups for p in PEDESTRIANS)
        lines.append(f'  {k}: {{pedestrians: {n}, description: "{v}"}}')
    lines.append("segments:                      # [x1, y1, x2, y2], walls (zero thickness)")
    lines += [f"  - {lst(w):<28} # {note}" for w, note in WALLS]
    lines.append("boxes:                         # furnishings: center [x, y], size [length, width], yaw")
    lines += [f"  - {{center: {lst(c)}, size: {lst(s)}, yaw: {f(y)}}}  # {note}" for c, s, y, note in BOXES]
    lines.append("circles:                       # [x, y, radius]")
    lines += [f"  - {lst(c):<20} # {note}" for c, note in CIRCLES]
    lines.append(
        "pedestrians:                    # route walked forth and back; wait: s paused at each end; pauses: s at each"
    )
    lines.append("                                # waypoint; walking_group: members walk abreast on offset routes")
    for p in PEDESTRIANS:
        extra = ""
        if p.pauses is not None:
            extra += f", pauses: {lst(p.pauses)}"
        if p.start_delay:
            extra += f", start_delay: {f(p.start_delay)}"
        if p.walking_group:
            extra += f", walking_group: {p.walking_group}"
        lines.append(f"  # {p.note}")
        lines.append(
            f"  - {{route: {lst(p.route)}, speed: {f(p.speed)}, radius: {f(p.radius)}, wait: {f(p.wait)}, "
            f"group: [{', '.join(p.groups)}]{extra}}}"
        )
    lines.append("tasks:                          # start [x, y, yaw], goal [x, y]; same 30 pairs per density")
    for d, dens in enumerate(DENSITIES):
        lines.append(f"  # {dens} density: tasks {d * TASKS_PER_DENSITY}-{(d + 1) * TASKS_PER_DENSITY - 1}")
        for i, t in enumerate(tasks):
            sd = d * TASKS_PER_DENSITY + i
            lines.append(
                f"  - {{start: {lst(t['start'])}, goal: {lst(t['goal'])}, seed: {sd}, group: {dens}}}"
                f"  # planned path {t['_len']:.1f} m"
            )
    return "\n".join(lines) + "\n"


def generate(seed: int = 2026) -> str:
    """The world file's text for ``seed``, validated (the world loads; routes clear the geometry)."""
    import yaml

    # Draw more candidates than needed (some fail the planner checks); the first 30 that pass are kept.
    cfg = EnvConfig(max_steps=2000, backend="torch")  # torch planner: no numba, the same code on every machine
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # elementwise ops give the same bits on any thread count; one is 5-10x faster here
    try:
        tasks = make_tasks(seed, cfg, candidates=2 * TASKS_PER_DENSITY)
    finally:
        torch.set_num_threads(threads)
    if len(tasks) < TASKS_PER_DENSITY:
        raise RuntimeError(f"only {len(tasks)} drawn tasks passed the planner checks")
    text = render_yaml(tasks[:TASKS_PER_DENSITY], seed)
    spec = WorldSpec.from_dict(yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader)), where="clinical")
    FileWorld(cfg, spec)
    for j, r in enumerate(spec.routes):
        c = route_clearance(spec, r)
        if c <= float(spec.ped_radius[j]) + 0.02:
            raise RuntimeError(
                f"pedestrian {j} route passes {c:.3f} m from the geometry (radius {float(spec.ped_radius[j])})"
            )
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--check", action="store_true", help="fail if the committed file differs")
    args = ap.parse_args()
    text = generate(args.seed)
    if args.check:
        same = Path(args.out).read_text() == text
        print("clinical.yaml is up to date" if same else "clinical.yaml differs from the generator's output")
        sys.exit(0 if same else 1)
    Path(args.out).write_text(text)
    print(f"wrote {args.out}: {text.count('seed: ')} tasks, {len(PEDESTRIANS)} pedestrians")


if __name__ == "__main__":
    main()
