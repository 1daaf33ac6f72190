"""Write the held-out clinical-logistics benchmark world: ``python scripts/make_clinical_world.py``.

The floor plan (walls, furnishings, pedestrian routes) is written out below by hand; the 30 start-goal
tasks are drawn deterministically (``--seed``, default 2026) from named places of the floor, each kept only if
it is in free space, reachable by the simulator's global planner and 6-24 m long along the planned path.
The same 30 start-goal pairs are used in each of the three crowd densities (a paired design: a density's
effect is not confounded with task difficulty); each of the 90 tasks has its own seed.

Output: ``src/dugmr/worlds/clinical.yaml`` (committed; no training code reads it). ``--check`` regenerates
in memory and fails if the committed file differs.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

from dugmr.sim.config import EnvConfig
from dugmr.sim.env import NavEnv
from dugmr.sim.geometry import distance_to_circles, distance_to_segments
from dugmr.sim.planner import BLOCKED_COST, Planner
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
# route (walked forth and back from its first waypoint), speed m/s, radius m, wait s at each end, groups, note
PEDESTRIANS: list[tuple[list[list[float]], float, float, float, list[str], str]] = [
    # low: 5 (also present in medium and high)
    ([[0.8, 8.3], [17.4, 8.3]], 0.9, 0.25, 2.0, LOW, "walks the main corridor H1"),
    ([[9.0, 0.6], [9.0, 15.4]], 0.8, 0.25, 3.0, LOW, "walks V1, crossing the central junction"),
    (
        [[0.8, 12.0], [3.6, 12.0], [4.2, 9.6], [4.2, 8.3]],
        0.6,
        0.22,
        15.0,
        LOW,
        "waits in the waiting area, then crosses into H1",
    ),
    ([[11.8, 8.0], [11.6, 12.5]], 0.7, 0.24, 8.0, LOW, "from H1 to the reception desk, waits there"),
    (
        [[16.0, 11.8], [14.6, 11.0], [13.4, 11.0], [13.4, 8.2], [12.0, 8.2]],
        0.8,
        0.23,
        4.0,
        LOW,
        "office 1 -> reception -> H1",
    ),
    # medium: +5
    ([[17.2, 7.9], [6.0, 7.9]], 1.1, 0.24, 1.0, MED, "fast walker in H1"),
    ([[9.2, 15.0], [9.2, 12.5], [7.3, 12.4], [5.0, 12.0]], 0.7, 0.25, 10.0, MED, "V1 -> waiting area, waits"),
    ([[2.0, 5.5], [2.0, 8.5], [6.0, 8.5], [6.0, 5.5]], 0.8, 0.22, 4.0, MED, "nurse: room A -> H1 -> room B"),
    ([[11.0, 3.5], [17.1, 3.5], [17.1, 7.9], [12.0, 7.9]], 0.8, 0.24, 2.0, MED, "porter: H2 -> V2 -> H1"),
    ([[11.4, 12.8], [10.8, 12.8]], 0.3, 0.25, 20.0, MED, "queues at the reception (mostly standing)"),
    # high: +6
    ([[1.0, 8.5], [17.4, 8.5]], 1.2, 0.24, 0.5, HIGH, "hurried walker in H1"),
    ([[9.4, 15.4], [9.4, 0.6]], 1.0, 0.23, 1.0, HIGH, "walks V1 the other way"),
    ([[0.8, 12.0], [6.8, 12.0], [7.4, 12.5], [8.9, 12.5], [8.9, 10.0]], 0.7, 0.22, 6.0, HIGH, "waiting area -> V1"),
    (
        [[16.0, 13.6], [14.6, 14.0], [13.4, 14.0], [12.5, 14.4], [10.6, 13.2], [9.0, 13.2]],
        0.8,
        0.23,
        5.0,
        HIGH,
        "office 2 -> reception -> V1",
    ),
    ([[6.5, 1.8], [6.5, 6.2]], 0.4, 0.25, 5.0, HIGH, "patient walking in room B"),
    ([[12.5, 1.5], [12.5, 3.3], [12.0, 3.3], [12.0, 5.6]], 0.7, 0.23, 3.0, HIGH, "storage -> across H2 -> supply room"),
]

DENSITIES = {
    "low": "5 pedestrians: corridor walkers, a waiting visitor, reception and office traffic",
    "medium": "10 pedestrians: + a fast corridor walker, a nurse between rooms, a porter loop, a reception queue",
    "high": "16 pedestrians: + a hurried walker, counter-flow in V1, cross traffic from offices, storage and rooms",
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
PATH_RANGE = (6.0, 24.0)  # m, planned path length (24 m at 0.22 m/s is 109 s of the 200 s timeout)


def world_dict(tasks: list[dict]) -> dict:
    return {
        "name": "clinical",
        "description": "held-out clinical-logistics floor, 18 m x 16 m (scripts/make_clinical_world.py)",
        "densities": {
            k: {"pedestrians": sum(k in p[4] for p in PEDESTRIANS), "description": v} for k, v in DENSITIES.items()
        },
        "segments": [w for w, _ in WALLS],
        "boxes": [{"center": c, "size": s, "yaw": y} for c, s, y, _ in BOXES],
        "circles": [c for c, _ in CIRCLES],
        "pedestrians": [
            {"route": r, "speed": sp, "radius": rd, "wait": wt, "group": g} for r, sp, rd, wt, g, _ in PEDESTRIANS
        ],
        "tasks": tasks,
    }


def geometry_distance(spec: WorldSpec, pts: torch.Tensor) -> torch.Tensor:
    """Distance [N] from points [N, 2] to the nearest wall, box edge or circle."""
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


def plan(world: FileWorld, task_ids: list[int]) -> dict[str, torch.Tensor]:
    """The planner's tables for the given tasks (same code as the env's reset)."""
    k = len(task_ids)
    td = world.sample(k, torch.Generator().manual_seed(0), task_id=torch.tensor(task_ids))
    s = {key: td.get(key) for key in td.keys()}
    planner = Planner(world.cfg.planner, backend=world.cfg.backend)
    s.update(planner.build(s))
    s["_planner"] = planner  # type: ignore[assignment]
    return s


def path_length(s: dict, i: int) -> float:
    """Length of the planned path of world ``i``: follow the look-ahead pointers from the start cell."""
    planner: Planner = s["_planner"]  # type: ignore[assignment]
    rows, cols = planner.cfg.size
    res = planner.cfg.resolution
    origin = s["origin"][i]
    r, c = planner.cell_of(s["start"][i : i + 1, :2], s["origin"][i : i + 1])
    cell = int(r * cols + c)
    gr, gc = planner.cell_of(s["goal"][i : i + 1], s["origin"][i : i + 1])
    goal = int(gr * cols + gc)

    def centre(flat: int) -> torch.Tensor:
        return origin + (torch.tensor([flat % cols, flat // cols], dtype=torch.float32) + 0.5) * res

    length, prev = 0.0, s["start"][i, :2]
    for _ in range(rows * cols):
        nxt = int(s["plan_lookahead"][i, cell])
        p = centre(nxt)
        length += float(torch.linalg.vector_norm(p - prev))
        prev = p
        if nxt == goal or nxt == cell:
            break
        cell = nxt
    return length + float(torch.linalg.vector_norm(s["goal"][i] - prev))


def reachable(s: dict) -> torch.Tensor:
    planner: Planner = s["_planner"]  # type: ignore[assignment]
    cols = planner.cfg.size[1]
    r, c = planner.cell_of(s["start"][:, :2], s["origin"])
    return s["plan_dist"].gather(1, (r * cols + c)[:, None])[:, 0] < BLOCKED_COST


def first_heading(s: dict, i: int) -> float:
    planner: Planner = s["_planner"]  # type: ignore[assignment]
    lg = planner.local_goal(s["start"][i : i + 1, :2], {k: v[i : i + 1] for k, v in s.items() if k != "_planner"})
    d = lg[0] - s["start"][i, :2]
    return math.atan2(float(d[1]), float(d[0]))


def start_is_calm(cfg: EnvConfig, draft: list[dict]) -> torch.Tensor:
    """[T] bool: a robot standing still at the start keeps CALM_CLEARANCE from everything for CALM_STEPS steps
    of the high density (pedestrians are deterministic), so no task opens with an unavoidable collision.
    """
    from tensordict import TensorDict

    k = len(draft)
    nav = _env_with_world(cfg, draft, k)
    td = nav.reset(TensorDict({"task_id": torch.arange(k)}, batch_size=[k]))
    worst = td["clearance"].reshape(k).clone()
    for _ in range(CALM_STEPS):
        td["action"] = torch.tensor([[-1.0, 0.0]]).expand(k, 2).clone()  # v = 0, w = 0
        td = nav.step(td)["next"]
        worst = torch.minimum(worst, td["clearance"].reshape(k))
    return worst >= CALM_CLEARANCE


def _env_with_world(cfg: EnvConfig, draft: list[dict], k: int) -> NavEnv:
    """A NavEnv over the draft world (written to a temporary world file, loaded as the env loads any)."""
    import dataclasses
    import tempfile

    import yaml

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "draft.yaml"
        path.write_text(yaml.safe_dump(world_dict(draft)))
        return NavEnv(dataclasses.replace(cfg, world_file=str(path)), num_envs=k, seed=0)


def make_tasks(seed: int, cfg: EnvConfig, candidates: int) -> list[dict]:
    gen = torch.Generator().manual_seed(seed)
    names = list(PLACES)
    probe = WorldSpec.from_dict(
        world_dict([{"start": [9.0, 8.0, 0.0], "goal": [9.0, 1.2], "group": "high"}]), where="clinical"
    )
    ends = torch.stack([r[0] for r in probe.routes] + [r[-1] for r in probe.routes])  # where pedestrians wait
    pairs: list[tuple[list[float], list[float]]] = []
    used: set[tuple[str, str]] = set()
    attempts = 0
    while len(pairs) < candidates:
        attempts += 1
        if attempts > 5000:
            raise RuntimeError(f"only {len(pairs)} tasks found")
        a, b = torch.randperm(len(names), generator=gen)[:2].tolist()
        if (names[a], names[b]) in used and attempts < 2000:
            continue
        pts = []
        for n in (names[a], names[b]):
            c, h = PLACES[n]
            u = torch.rand(2, generator=gen) * 2 - 1
            pts.append([round(c[0] + h[0] * float(u[0]), 2), round(c[1] + h[1] * float(u[1]), 2)])
        xy = torch.tensor(pts)
        if float(geometry_distance(probe, xy).min()) < MIN_CLEARANCE:
            continue
        if float(torch.cdist(xy, ends).min()) < END_DISTANCE:
            continue
        pairs.append((pts[0], pts[1]))
        used.add((names[a], names[b]))
    # Planner checks and headings (heading: along the planned path, +- 60 degrees, rounded).
    draft = [{"start": [*p[0], 0.0], "goal": p[1], "group": "high"} for p in pairs]
    world = FileWorld(cfg, WorldSpec.from_dict(world_dict(draft), where="clinical"))
    s = plan(world, list(range(len(draft))))
    ok = reachable(s) & start_is_calm(cfg, draft)
    tasks = []
    for i, t in enumerate(draft):
        length = path_length(s, i)
        if not bool(ok[i]) or not PATH_RANGE[0] <= length <= PATH_RANGE[1]:
            continue
        yaw = first_heading(s, i) + (float(torch.rand(1, generator=gen)) * 2 - 1) * math.pi / 3
        yaw = math.atan2(math.sin(yaw), math.cos(yaw))
        tasks.append({"start": [t["start"][0], t["start"][1], round(yaw, 3)], "goal": t["goal"], "_len": length})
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
        n = sum(k in p[4] for p in PEDESTRIANS)
        lines.append(f'  {k}: {{pedestrians: {n}, description: "{v}"}}')
    lines.append("segments:                      # [x1, y1, x2, y2], walls (zero thickness)")
    lines += [f"  - {lst(w):<28} # {note}" for w, note in WALLS]
    lines.append("boxes:                         # furnishings: center [x, y], size [length, width], yaw")
    lines += [f"  - {{center: {lst(c)}, size: {lst(s)}, yaw: {f(y)}}}  # {note}" for c, s, y, note in BOXES]
    lines.append("circles:                       # [x, y, radius]")
    lines += [f"  - {lst(c):<20} # {note}" for c, note in CIRCLES]
    lines.append("pedestrians:                    # route walked forth and back; wait: s paused at each end")
    for r, sp, rd, wt, g, note in PEDESTRIANS:
        lines.append(f"  # {note}")
        lines.append(
            f"  - {{route: {lst(r)}, speed: {f(sp)}, radius: {f(rd)}, wait: {f(wt)}, group: [{', '.join(g)}]}}"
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--check", action="store_true", help="fail if the committed file differs")
    args = ap.parse_args()
    # Draw more candidates than needed (some fail the planner checks); the first 30 that pass are kept.
    tasks = make_tasks(args.seed, EnvConfig(max_steps=2000), candidates=2 * TASKS_PER_DENSITY)
    if len(tasks) < TASKS_PER_DENSITY:
        sys.exit(f"only {len(tasks)} drawn tasks passed the planner checks")
    text = render_yaml(tasks[:TASKS_PER_DENSITY], args.seed)
    spec = WorldSpec.from_dict(__import__("yaml").safe_load(text), where="clinical")
    FileWorld(EnvConfig(max_steps=2000), spec)
    for j, r in enumerate(spec.routes):
        c = route_clearance(spec, r)
        if c <= float(spec.ped_radius[j]) + 0.02:
            sys.exit(f"pedestrian {j} route passes {c:.3f} m from the geometry (radius {float(spec.ped_radius[j])})")
    if args.check:
        same = Path(args.out).read_text() == text
        print("clinical.yaml is up to date" if same else "clinical.yaml differs from the generator's output")
        sys.exit(0 if same else 1)
    Path(args.out).write_text(text)
    print(f"wrote {args.out}: {len(spec.tasks)} tasks, {len(spec.routes)} pedestrians")


if __name__ == "__main__":
    main()
