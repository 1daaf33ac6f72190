"""Worlds: static geometry, pedestrian routes and start-goal tasks, generated in batches.

A batch of worlds is a :class:`tensordict.TensorDict` with ``batch_size=[k]`` and these entries (S segments,
C static circles, P pedestrian slots, W waypoints per route, all padded; masks say which slots are real)::

    segments       [k, S, 4]    x1, y1, x2, y2 (walls and box edges)
    seg_mask       [k, S]       bool
    circles        [k, C, 3]    x, y, radius (round furniture)
    circ_mask      [k, C]       bool
    ped_route      [k, P, W, 2] waypoints, walked forth and back
    ped_route_len  [k, P]       int, number of real waypoints (>= 2)
    ped_start      [k, P, 2]    initial position (on the route)
    ped_start_wp   [k, P]       int, index of the first waypoint to walk to
    ped_speed      [k, P]       preferred speed, m/s
    ped_radius     [k, P]       m
    ped_wait       [k, P]       pause at each route end, s
    ped_pause      [k, P, W]    pause on reaching each intermediate waypoint, s (the ends pause ped_wait)
    ped_start_delay [k, P]      s standing at the start before walking
    ped_mode       [k, P]       int, behaviour mode: index into dugmr.sim.config.PEDESTRIAN_MODES
    ped_party      [k, P]       int, walking group (-1 = alone): members do not repel each other
    ped_traits     [k, P, T]    optional: per-pedestrian perception values (dugmr.sim.kernels.PED_TRAITS),
                                 procedural worlds with pedestrians.animated_ranges / reactive_ranges only
    ped_mask       [k, P]       bool
    start          [k, 3]       robot x, y, yaw
    goal           [k, 2]       final goal x, y
    origin         [k, 2]       lower-left corner of the planner grid

Two generators share this layout: :class:`ProceduralCorridors` (training) and :class:`FileWorld` (a YAML map
with fixed tasks, see ``docs/worlds.md``). Nothing here is visible to a policy; the env copies only what a
real robot would sense.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import yaml
from tensordict import TensorDict

from dugmr.errors import WorldFileError
from dugmr.sim import world_checks
from dugmr.sim.config import FURNITURE, PEDESTRIAN_MODES, EnvConfig, ModeMix, ProceduralWorldConfig
from dugmr.sim.geometry import distance_to_circles, distance_to_segments
from dugmr.sim.pedestrians import draw_traits, traits_active

# Cardinal directions of arm slots: +x, +y, -x, -y.
_DIRS = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
WAYPOINTS = 3  # procedural routes: arm point, junction centre, arm point
# The building layout (BuildingConfig): per direction 2 hall stubs, 2 x 4 notch walls, 6 doorway walls; routes
# of 7 waypoints (arm point, two doorway points, junction, two doorway points, arm point).
BUILDING_SEGMENTS = 16
BUILDING_WAYPOINTS = 7
FURNITURE_WALL_GAP = 0.1  # m, most a piece of furniture stands off its wall
BUILDING_CANDIDATES = 128  # obstacle candidates per slot, in one round (the corridors: 4 rounds of 32)


def _uniform(gen: torch.Generator, shape: tuple[int, ...], lo: float, hi: float) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(shape, generator=gen)


def draw_modes(mix: ModeMix, u: torch.Tensor) -> torch.Tensor:
    """Mode codes (long, shape of ``u``) for uniform draws ``u`` in [0, 1): the inverse CDF of the shares."""
    edges = torch.tensor(mix.shares(), dtype=torch.float64).cumsum(0)[:-1]
    return torch.bucketize(u.to(torch.float64), edges, right=True).clamp(max=len(PEDESTRIAN_MODES) - 1)


def box_segments(center: torch.Tensor, half: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Edges [..., 4, 4] of rectangles with ``center`` [..., 2], half-extents ``half`` [..., 2], ``yaw`` [...]."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    sx = torch.tensor([1.0, -1.0, -1.0, 1.0])
    sy = torch.tensor([1.0, 1.0, -1.0, -1.0])
    lx = half[..., None, 0] * sx  # [..., 4]
    ly = half[..., None, 1] * sy
    cx = center[..., None, 0] + c[..., None] * lx - s[..., None] * ly
    cy = center[..., None, 1] + s[..., None] * lx + c[..., None] * ly
    corners = torch.stack([cx, cy], dim=-1)  # [..., 4, 2]
    nxt = corners.roll(-1, dims=-2)
    return torch.cat([corners, nxt], dim=-1)


@dataclass
class ProceduralCorridors:
    """Straight, L and T corridors with obstacles and pedestrians, sampled in a batch (no per-world loop).

    Layout: a junction square of side ``w`` centred at the origin; an arm of length ``L`` in each used
    cardinal direction (straight: two opposite, L: two perpendicular, T: three), the whole randomly rotated
    by a multiple of 90 degrees. Each direction contributes three wall segments when it has an arm (two
    sides and an end wall at ``L``) and one (the junction side) when it has none.
    """

    cfg: EnvConfig

    @property
    def wcfg(self) -> ProceduralWorldConfig:
        return self.cfg.world

    @property
    def building(self) -> bool:
        """Whether a building feature or a scripted encounter is on (:class:`BuildingConfig`,
        :class:`EncounterConfig`): then the building layout (more segment and waypoint slots), else the plain
        corridors exactly as before those features existed."""
        return self.wcfg.building.active() or self.cfg.pedestrians.encounters.active()

    @property
    def num_segments(self) -> int:
        extra = 4 * BUILDING_SEGMENTS if self.building else 0
        return 12 + extra + 4 * self.wcfg.max_obstacles

    @property
    def num_circles(self) -> int:
        return self.wcfg.max_obstacles

    @property
    def num_pedestrians(self) -> int:
        return self.cfg.pedestrians.max_count

    @property
    def num_waypoints(self) -> int:
        return BUILDING_WAYPOINTS if self.building else WAYPOINTS

    @property
    def num_tasks(self) -> int:
        return 0

    def sample(self, k: int, gen: torch.Generator, task_id: torch.Tensor | None = None) -> TensorDict:
        if task_id is not None and bool((task_id.reshape(-1) >= 0).any()):
            raise ValueError("task_id: procedural corridors have no tasks (only -1, 'draw one', is allowed)")
        w = self.wcfg
        kinds = torch.tensor([{"straight": 0, "L": 1, "T": 2}[n] for n in w.kinds])
        probs = torch.tensor(w.kind_probs, dtype=torch.float32)
        kind = kinds[torch.multinomial(probs, k, replacement=True, generator=gen)]  # [k]
        # Arms in canonical directions, then rotated: straight {-x, +x}, L {-x, +y}, T {-x, +x, +y}.
        has_arm = torch.zeros(k, 4, dtype=torch.bool)
        has_arm[:, 2] = True
        has_arm[:, 0] = kind != 1
        has_arm[:, 1] = kind != 0
        rot = torch.randint(0, 4, (k,), generator=gen)
        idx = (torch.arange(4)[None, :] - rot[:, None]) % 4
        has_arm = torch.gather(has_arm, 1, idx)  # direction d has the arm of canonical d - rot
        width = _uniform(gen, (k,), *w.width)
        length = _uniform(gen, (k, 4), *w.arm_length)
        half = width / 2
        building = self.building
        inner, any_arm = half, has_arm  # junction half-side; arms including dead-end stubs
        if building:
            inner, any_arm, length = self._junction(has_arm, half, length, gen)
        else:
            segments, seg_mask = self._walls(has_arm, half, length)

        # Route: start on arm a, goal on arm b != a, route_length apart along the centreline.
        a, b = self._two_arms(has_arm, gen)
        la = torch.gather(length, 1, a[:, None])[:, 0] - w.end_margin
        lb = torch.gather(length, 1, b[:, None])[:, 0] - w.end_margin
        route = _uniform(gen, (k,), *w.route_length).clamp(max=la + lb)
        s_lo = (route - lb).clamp(min=0.0)
        s_hi = torch.minimum(route, la)
        sa = s_lo + (s_hi - s_lo) * torch.rand(k, generator=gen)
        sb = route - sa
        free_half = (half - 0.3).clamp(min=0.0)
        ua, va = _DIRS[a], _DIRS[(a + 1) % 4]
        ub, vb = _DIRS[b], _DIRS[(b + 1) % 4]
        ja = _uniform(gen, (k,), -w.lateral_jitter, w.lateral_jitter) * free_half
        jb = _uniform(gen, (k,), -w.lateral_jitter, w.lateral_jitter) * free_half
        start_xy = ua * sa[:, None] + va * ja[:, None]
        goal = ub * sb[:, None] + vb * jb[:, None]
        first = torch.where((sa > 0.5)[:, None], torch.zeros_like(start_xy), goal)
        heading = torch.atan2(first[:, 1] - start_xy[:, 1], first[:, 0] - start_xy[:, 0])
        yaw = heading + _uniform(gen, (k,), -w.start_yaw_noise, w.start_yaw_noise)
        start = torch.cat([start_xy, yaw[:, None]], dim=-1)

        lay: dict[str, torch.Tensor] | None = None
        if building:
            lay = {"inner": inner, "any_arm": any_arm, "length": length, "a": a, "b": b, "sa": sa, "sb": sb}
            lay.update(self._passages(has_arm, half, inner, length, a, b, sa, sb, gen))
            lay.update(self._notches(has_arm, half, inner, length, lay, gen))
            segments, seg_mask = self._building_walls(any_arm, half, inner, length, lay)
        obs_seg, obs_seg_mask, circles, circ_mask, blobs = self._obstacles(
            has_arm, half, length, start_xy, goal, gen, lay
        )
        segments = torch.cat([segments, obs_seg], dim=1)
        seg_mask = torch.cat([seg_mask, obs_seg_mask], dim=1)
        if lay is None:
            peds = self._pedestrians(has_arm, half, length, start_xy, goal, blobs, gen)
        else:
            peds = self._building_pedestrians(has_arm, half, length, start_xy, goal, blobs, lay, gen)
        pc = self.cfg.pedestrians
        if traits_active(pc):  # drawn only when a range is set: without one the stream is what it was
            peds["ped_traits"] = draw_traits(pc, k, peds["ped_mask"].shape[1], gen)
        extent = w.arm_length[1] + 0.5
        origin = torch.full((k, 2), -extent)
        return TensorDict(
            {
                "segments": segments,
                "seg_mask": seg_mask,
                "circles": circles,
                "circ_mask": circ_mask,
                "start": start,
                "goal": goal,
                "origin": origin,
                **peds,
                "task_id": torch.full((k,), -1, dtype=torch.long),  # procedural worlds have no task ids
            },
            batch_size=[k],
        )

    # --- pieces -------------------------------------------------------------------------------------

    @staticmethod
    def _walls(has_arm: torch.Tensor, half: torch.Tensor, length: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """[k, 12, 4] wall segments: per direction, arm sides + end wall, or the junction side alone."""
        u = _DIRS[None, :, :]  # [1, 4, 2]
        v = _DIRS[[1, 2, 3, 0]][None, :, :]
        h = half[:, None, None]  # [k, 1, 1]
        big = length[:, :, None]  # [k, 4, 1]

        def pt(su: torch.Tensor, sv: torch.Tensor) -> torch.Tensor:
            return u * su + v * sv  # [k, 4, 2]

        left = torch.cat([pt(h, h), pt(big, h)], dim=-1)
        right = torch.cat([pt(h, -h), pt(big, -h)], dim=-1)
        end = torch.cat([pt(big, -h), pt(big, h)], dim=-1)
        side = torch.cat([pt(h, -h), pt(h, h)], dim=-1)
        first = torch.where(has_arm[..., None], left, side)
        segs = torch.stack([first, right, end], dim=2)  # [k, 4, 3, 4]
        mask = torch.stack([torch.ones_like(has_arm), has_arm, has_arm], dim=2)
        return segs.reshape(-1, 12, 4), mask.reshape(-1, 12)

    @staticmethod
    def _two_arms(has_arm: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Two distinct arm directions per world, uniformly among the arms present."""
        w1 = has_arm.float()
        a = torch.multinomial(w1, 1, generator=gen)[:, 0]
        w2 = w1.scatter(1, a[:, None], 0.0)
        b = torch.multinomial(w2, 1, generator=gen)[:, 0]
        return a, b

    def _arm_points(
        self,
        has_arm: torch.Tensor,
        half: torch.Tensor,
        length: torch.Tensor,
        shape: tuple[int, ...],
        inset: torch.Tensor,
        lateral: torch.Tensor,
        gen: torch.Generator,
        inner: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Random points on random arms: along-arm in [inner + inset, L - end_margin - inset].

        ``shape`` = (k, n...) leading dims; ``inset`` and ``lateral`` broadcast to it (``lateral`` is the
        lateral coordinate); ``inner`` [k] is the junction's half-side (default ``half``, the corridor's).
        Returns (xy [..., 2], direction index, along, lateral).
        """
        k = has_arm.shape[0]
        n = int(math.prod(shape[1:]))
        d = torch.multinomial(has_arm.float(), n, replacement=True, generator=gen).reshape(shape)
        arm_len = torch.gather(length, 1, d.reshape(k, -1)).reshape(shape)
        hb = (half if inner is None else inner).reshape((k,) + (1,) * (len(shape) - 1))
        lo = hb + inset
        hi = (arm_len - self.wcfg.end_margin - inset).clamp(min=lo)
        along = lo + (hi - lo) * torch.rand(shape, generator=gen)
        xy = _DIRS[d] * along[..., None] + _DIRS[(d + 1) % 4] * lateral[..., None]
        return xy, d, along, lateral

    def _obstacles(
        self,
        has_arm: torch.Tensor,
        half: torch.Tensor,
        length: torch.Tensor,
        start: torch.Tensor,
        goal: torch.Tensor,
        gen: torch.Generator,
        lay: dict[str, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Boxes and circles against a wall, never blocking: see :class:`ProceduralWorldConfig`.

        With a building layout ``lay`` (:meth:`_passages`, :meth:`_notches`) a share of them is furniture
        (:class:`BuildingConfig`), and a candidate is also refused where it would leave less than ``min_gap``
        beside it, stand in or next to a doorway, or in front of a recess.

        Obstacles are placed one slot at a time (a loop over the few slots, vectorised over worlds and
        candidates); a candidate is kept when it is far enough from start, goal and the obstacles already
        placed that two obstacles can never close the corridor between them. A slot no candidate fits gets
        up to ``PLACEMENT_ROUNDS`` rounds of fresh candidates; after that it stays empty (rare: the lower
        bound ``world.obstacles[0]`` is met in practice, see tests/test_worlds.py).
        """
        w = self.wcfg
        k, m, cand = has_arm.shape[0], w.max_obstacles, 32
        rounds = self.PLACEMENT_ROUNDS
        if lay is not None:  # one round of many candidates: a round's cost is mostly fixed per-op overhead
            cand, rounds = BUILDING_CANDIDATES, 1
        n_obs = torch.randint(w.obstacles[0], w.obstacles[1] + 1, (k,), generator=gen)
        centers = torch.zeros(k, m, 2)
        halves = torch.zeros(k, m, 2)  # along, lateral half-extent
        dirs = torch.zeros(k, m, dtype=torch.long)
        is_box = torch.rand(k, m, generator=gen) < w.box_prob
        furn = None
        if lay is not None and w.building.furniture_share > 0:
            bl = w.building
            is_furn = torch.rand(k, m, generator=gen) < bl.furniture_share
            weights = torch.tensor(bl.furniture_weights, dtype=torch.float32)
            fkind = torch.multinomial(weights, k * m, replacement=True, generator=gen).reshape(k, m)
            furn = (is_furn, fkind)
            is_box = torch.where(is_furn, fkind != FURNITURE.index("chair"), is_box)
        placed = torch.zeros(k, m, dtype=torch.bool)
        hb = half[:, None]
        for j in range(m):
            for _attempt in range(rounds):  # more candidates only where the slot is still empty
                self._place_slot(
                    j,
                    k,
                    cand,
                    hb,
                    half,
                    has_arm,
                    length,
                    start,
                    goal,
                    n_obs,
                    is_box,
                    centers,
                    halves,
                    dirs,
                    placed,
                    gen,
                    lay,
                    furn,
                )
                if bool((placed[:, j] | (j >= n_obs)).all()):
                    break
        yaw = torch.atan2(_DIRS[dirs][..., 1], _DIRS[dirs][..., 0])
        segs = box_segments(centers, halves, yaw).reshape(k, 4 * m, 4)
        seg_mask = (placed & is_box)[:, :, None].expand(k, m, 4).reshape(k, 4 * m)
        circles = torch.cat([centers, halves[..., 1:2]], dim=-1)
        circ_mask = placed & ~is_box
        blobs = torch.cat([centers, torch.linalg.vector_norm(halves, dim=-1, keepdim=True)], dim=-1)
        blobs[..., 2] = torch.where(placed, blobs[..., 2], torch.full_like(blobs[..., 2], -1.0))
        return segs, seg_mask, circles, circ_mask, blobs

    PLACEMENT_ROUNDS = 4  # rounds of candidates per obstacle slot

    def _place_slot(
        self,
        j,
        k,
        cand,
        hb,
        half,
        has_arm,
        length,
        start,
        goal,
        n_obs,
        is_box,
        centers,
        halves,
        dirs,
        placed,
        gen,
        lay=None,
        furn=None,
    ) -> None:  # noqa: ANN001 - internal helper of _obstacles, tensors in place
        """One round of candidates for obstacle slot ``j`` (writes ``centers``, ``halves``, ``dirs``, ``placed``)."""
        w = self.wcfg
        h_lat = _uniform(gen, (k, cand), *w.obstacle_size)
        h_along = torch.where(is_box[:, j : j + 1], _uniform(gen, (k, cand), *w.obstacle_size), h_lat)
        if furn is not None:  # furniture: half-extents of the slot's kind, the long side along the wall
            is_furn, fkind = furn
            f_along, f_lat = self._furniture_halves(k, cand, fkind[:, j] == FURNITURE.index("chair"), gen)
            h_along = torch.where(is_furn[:, j : j + 1], f_along, h_along)
            h_lat = torch.where(is_furn[:, j : j + 1], f_lat, h_lat)
        gap_max = (2 * hb - 2 * h_lat - w.min_gap).clamp(min=0.0)
        g = gap_max * torch.rand(k, cand, generator=gen) ** 2  # mostly flush with the wall
        if furn is not None:  # furniture stands against the wall (up to FURNITURE_WALL_GAP from it)
            g = torch.where(furn[0][:, j : j + 1], g.clamp(max=FURNITURE_WALL_GAP), g)
        side = torch.where(torch.rand(k, cand, generator=gen) < 0.5, -1.0, 1.0)
        lateral = side * (hb - h_lat - g)
        inner = None if lay is None else lay["inner"]
        xy, d, along, _ = self._arm_points(has_arm, half, length, (k, cand), h_along + 0.1, lateral, gen, inner)
        radius = torch.sqrt(h_lat**2 + h_along**2)
        ok = (torch.linalg.vector_norm(xy - start[:, None], dim=-1) > w.start_clearance + radius) & (
            torch.linalg.vector_norm(xy - goal[:, None], dim=-1) > w.start_clearance + radius
        )
        if lay is not None:
            # start_clearance from the obstacle's surface, not from its bounding circle (a bed's is 1.1 m)
            u, v = _DIRS[d], _DIRS[(d + 1) % 4]
            ok = torch.ones_like(ok)
            for p in (start, goal):
                rel = p[:, None, :2] - xy
                dx = ((rel * u).sum(-1).abs() - h_along).clamp(min=0.0)
                dy = ((rel * v).sum(-1).abs() - h_lat).clamp(min=0.0)
                ok &= torch.hypot(dx, dy) > w.start_clearance
            ok &= self._clear_of_features(lay, d, along, side, h_along, h_lat, hb)
        if j > 0 and lay is not None:
            ok &= self._apart_on_arm(
                d, lateral, along, h_along, h_lat, centers[:, :j], dirs[:, :j], halves[:, :j], placed[:, :j]
            )
        elif j > 0:
            # Bounding circles apart by at least min_gap + margin: no pair can seal the corridor.
            prev_r = torch.linalg.vector_norm(halves[:, :j], dim=-1)  # [k, j]
            dist = torch.linalg.vector_norm(xy[:, :, None] - centers[:, None, :j], dim=-1)
            sep_ok = (dist > radius[:, :, None] + prev_r[:, None, :] + w.min_gap + 0.2) | ~placed[:, None, :j]
            ok &= sep_ok.all(dim=-1)
        ok &= j < n_obs[:, None]
        any_ok = ok.any(dim=1) & ~placed[:, j]  # keep what earlier rounds placed
        pick = ok.float().argmax(dim=1)

        def take(t: torch.Tensor, pick: torch.Tensor = pick) -> torch.Tensor:
            return t.gather(1, pick[:, None])[:, 0]

        sel = any_ok[:, None]
        centers[:, j] = torch.where(sel, xy.gather(1, pick[:, None, None].expand(k, 1, 2))[:, 0], centers[:, j])
        halves[:, j, 0] = torch.where(any_ok, take(h_along), halves[:, j, 0])
        halves[:, j, 1] = torch.where(any_ok, take(h_lat), halves[:, j, 1])
        dirs[:, j] = torch.where(any_ok, take(d), dirs[:, j])
        placed[:, j] |= any_ok

    def _pedestrians(
        self,
        has_arm: torch.Tensor,
        half: torch.Tensor,
        length: torch.Tensor,
        start: torch.Tensor,
        goal: torch.Tensor,
        blobs: torch.Tensor,
        gen: torch.Generator,
    ) -> dict[str, torch.Tensor]:
        """Routes arm point -> junction centre -> another arm point, kept clear of obstacles."""
        pc, w = self.cfg.pedestrians, self.wcfg
        k, p, cand = has_arm.shape[0], pc.max_count, 8
        radius = _uniform(gen, (k, p), *pc.radius)
        speed = _uniform(gen, (k, p), *pc.speed)
        wait = _uniform(gen, (k, p), *pc.wait_time)
        n_ped = torch.randint(pc.count[0], pc.count[1] + 1, (k,), generator=gen)
        mask = torch.arange(p)[None, :] < n_ped[:, None]
        free = (half[:, None, None] - radius[..., None] - 0.05).clamp(min=0.0)  # [k, p, 1]

        def endpoint() -> torch.Tensor:
            lat = _uniform(gen, (k, p, cand), -1.0, 1.0) * pc.lateral_offset * free
            xy, _, _, _ = self._arm_points(has_arm, half, length, (k, p, cand), radius[..., None], lat, gen)
            # Keep clear of obstacles (bounding circles); take the first clear candidate.
            d = torch.linalg.vector_norm(xy[:, :, :, None] - blobs[:, None, None, :, :2], dim=-1)
            clear = (d > blobs[:, None, None, :, 2] + radius[..., None, None] + 0.15).all(dim=-1)
            pick = clear.float().argmax(dim=-1)
            return xy.gather(2, pick[..., None, None].expand(k, p, 1, 2))[:, :, 0]

        e0, e1 = endpoint(), endpoint()
        centre = _uniform(gen, (k, p, 2), -1.0, 1.0) * pc.lateral_offset * free
        route = torch.stack([e0, centre, e1], dim=2)  # [k, p, 3, 2]
        # Initial position: a random point of the route, away from the robot's start.
        leg = torch.randint(0, 2, (k, p, cand), generator=gen)
        frac = torch.rand(k, p, cand, generator=gen)
        a = route.gather(2, leg[..., None].expand(k, p, cand, 2))
        b = route.gather(2, (leg + 1)[..., None].expand(k, p, cand, 2))
        pos = a + frac[..., None] * (b - a)
        dist = torch.linalg.vector_norm(pos - start[:, None, None], dim=-1)
        d_obs = torch.linalg.vector_norm(pos[:, :, :, None] - blobs[:, None, None, :, :2], dim=-1)
        clear = (d_obs > blobs[:, None, None, :, 2] + radius[..., None, None] + 0.05).all(dim=-1)
        # Prefer candidates clear of obstacles, then away from the robot, then farthest from it.
        far = dist > w.start_clearance + radius[..., None]
        score = 1e6 * clear.float() + 1e3 * far.float() + dist
        pick = score.argmax(dim=-1)
        ped_start = pos.gather(2, pick[..., None, None].expand(k, p, 1, 2))[:, :, 0]
        start_wp = leg.gather(2, pick[..., None])[..., 0] + 1
        shares = pc.modes.shares()
        if max(shares) == 1.0:  # one mode: no draw, so the default (all reactive) leaves the stream unchanged
            mode = torch.full((k, p), shares.index(1.0), dtype=torch.long)
        else:
            mode = draw_modes(pc.modes, torch.rand(k, p, generator=gen))
        return {
            "ped_route": route,
            "ped_route_len": torch.full((k, p), WAYPOINTS, dtype=torch.long),
            "ped_start": ped_start,
            "ped_start_wp": start_wp,
            "ped_speed": speed,
            "ped_radius": radius,
            "ped_wait": wait,
            "ped_pause": torch.zeros(k, p, WAYPOINTS),
            "ped_start_delay": torch.zeros(k, p),
            "ped_mode": mode,
            "ped_party": torch.full((k, p), -1, dtype=torch.long),
            "ped_mask": mask,
        }

    # --- building features (BuildingConfig, EncounterConfig) -------------------------------------------

    def _junction(
        self, has_arm: torch.Tensor, half: torch.Tensor, length: torch.Tensor, gen: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Junction half-side [k] (an open hall or the corridor's half width), arms with the dead-end stubs
        [k, 4], and arm lengths [k, 4] (route arms reach at least 2 m beyond a hall; stubs are short)."""
        bl, w = self.wcfg.building, self.wcfg
        k = has_arm.shape[0]
        inner = half
        if bl.open_junction_prob > 0:
            hall = torch.rand(k, generator=gen) < bl.open_junction_prob
            side = _uniform(gen, (k,), *bl.open_junction_size)
            inner = torch.where(hall, torch.maximum(side / 2, half), half)
        any_arm = has_arm
        if bl.stub_arm_prob > 0:
            stub = ~has_arm & (torch.rand(k, 4, generator=gen) < bl.stub_arm_prob)
            stub_len = (inner[:, None] + _uniform(gen, (k, 4), *bl.stub_arm_length)).clamp(max=w.arm_length[1])
            length = torch.where(stub, stub_len, length)
            any_arm = has_arm | stub
        length = torch.where(has_arm, torch.maximum(length, inner[:, None] + 2.0).clamp(max=w.arm_length[1]), length)
        return inner, any_arm, length

    def _passages(
        self,
        has_arm: torch.Tensor,
        half: torch.Tensor,
        inner: torch.Tensor,
        length: torch.Tensor,
        a: torch.Tensor,
        b: torch.Tensor,
        sa: torch.Tensor,
        sb: torch.Tensor,
        gen: torch.Generator,
    ) -> dict[str, torch.Tensor]:
        """One doorway or narrow passage per route arm at most ([k, 4] each): ``pass_on``, its centre
        ``pass_s`` along the arm, depth ``pass_len``, opening ``pass_width`` and the opening's lateral centre
        ``pass_c``. The robot's start and goal keep 0.6 m from its walls (outside it)."""
        bl, w = self.wcfg.building, self.wcfg
        k, cand = has_arm.shape[0], 8
        zeros = torch.zeros(k, 4)
        out = {"pass_on": torch.zeros(k, 4, dtype=torch.bool), "pass_s": zeros, "pass_len": zeros}
        out.update(pass_width=zeros, pass_c=zeros)
        if bl.passage_prob <= 0:
            return out
        want = has_arm & (torch.rand(k, 4, generator=gen) < bl.passage_prob)
        wp = _uniform(gen, (k, 4, cand), *bl.passage_width)
        ell = _uniform(gen, (k, 4, cand), *bl.passage_length)
        lo = inner[:, None, None] + ell / 2 + 0.5
        hi = length[:, :, None] - w.end_margin - ell / 2 - 0.3
        s = lo + (hi - lo) * torch.rand(k, 4, cand, generator=gen)
        c = _uniform(gen, (k, 4, cand), -1.0, 1.0) * (half[:, None, None] - wp / 2).clamp(min=0.0)
        ok = (hi >= lo) & (2 * half[:, None, None] >= wp + 0.1)  # a narrower corridor is its own passage
        arm = torch.arange(4)[None, :, None]
        for r, pos in ((a, sa), (b, sb)):  # start and goal outside the doorway
            ok &= (arm != r[:, None, None]) | ((s - pos[:, None, None]).abs() > ell / 2 + 0.6)
        pick = ok.float().argmax(-1, keepdim=True)

        def take(t: torch.Tensor) -> torch.Tensor:
            return t.gather(2, pick)[..., 0]

        out["pass_on"] = want & ok.any(-1)
        out.update(pass_s=take(s), pass_len=take(ell), pass_width=take(wp), pass_c=take(c))
        return out

    def _notches(
        self,
        has_arm: torch.Tensor,
        half: torch.Tensor,
        inner: torch.Tensor,
        length: torch.Tensor,
        lay: dict[str, torch.Tensor],
        gen: torch.Generator,
    ) -> dict[str, torch.Tensor]:
        """At most one notch per side wall of a route arm ([k, 4, 2]; side 0 = +v, 1 = -v of the arm frame):
        ``notch_on``, ``notch_a`` .. ``notch_b`` along the arm, ``notch_depth`` into the wall, ``notch_dead``
        (a dead-end branch, else a recess). Notches keep 0.3 m from a doorway; next to a neighbouring arm a
        notch stays on its side of the diagonal between the two arms (depth < a - half), so two notches
        cannot overlap in the corner between them."""
        bl, w = self.wcfg.building, self.wcfg
        k, cand = has_arm.shape[0], 4
        out = {"notch_on": torch.zeros(k, 4, 2, dtype=torch.bool), "notch_dead": torch.zeros(k, 4, 2, dtype=torch.bool)}
        out.update(notch_a=torch.zeros(k, 4, 2), notch_b=torch.zeros(k, 4, 2), notch_depth=torch.zeros(k, 4, 2))
        if bl.recess_prob + bl.dead_end_prob <= 0:
            return out
        u = torch.rand(k, 4, 2, generator=gen)
        dead = (u >= bl.recess_prob) & (u < bl.recess_prob + bl.dead_end_prob)
        want = has_arm[..., None] & ((u < bl.recess_prob) | dead)
        shape = (k, 4, 2, cand)
        width = torch.where(
            dead[..., None], _uniform(gen, shape, *bl.dead_end_width), _uniform(gen, shape, *bl.recess_width)
        )
        depth = torch.where(
            dead[..., None], _uniform(gen, shape, *bl.dead_end_depth), _uniform(gen, shape, *bl.recess_depth)
        )
        lo = inner[:, None, None, None] + 0.3
        hi = length[:, :, None, None] - w.end_margin - width
        a0 = lo + (hi - lo) * torch.rand(shape, generator=gen)
        ok = hi >= lo
        p_on, p_s, p_l = (lay[n][:, :, None, None] for n in ("pass_on", "pass_s", "pass_len"))
        ok &= ~p_on | (a0 > p_s + p_l / 2 + 0.3) | (a0 + width < p_s - p_l / 2 - 0.3)
        neighbour = torch.stack([has_arm[:, [1, 2, 3, 0]], has_arm[:, [3, 0, 1, 2]]], dim=-1)[..., None]
        depth = torch.where(neighbour, torch.minimum(depth, a0 - half[:, None, None, None] - 0.1), depth)
        ok &= depth >= 0.2
        pick = ok.float().argmax(-1, keepdim=True)

        def take(t: torch.Tensor) -> torch.Tensor:
            return t.gather(3, pick)[..., 0]

        out["notch_on"] = want & ok.any(-1)
        out["notch_dead"] = dead & out["notch_on"]
        a_sel = take(a0)
        out.update(notch_a=a_sel, notch_b=a_sel + take(width), notch_depth=take(depth))
        return out

    @staticmethod
    def _building_walls(
        any_arm: torch.Tensor,
        half: torch.Tensor,
        inner: torch.Tensor,
        length: torch.Tensor,
        lay: dict[str, torch.Tensor],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """[k, 12 + 4 * BUILDING_SEGMENTS, 4] walls: the 12 of :meth:`_walls` (side walls ending where a notch
        starts, the junction sides at ``inner``), then per direction: the hall's two side stubs, per side
        wall the rest beyond its notch and the notch's three walls, and a doorway's six (two cross walls on
        each face of the passage, two passage sides)."""
        u = _DIRS[None, :, :]
        v = _DIRS[[1, 2, 3, 0]][None, :, :]
        h = half[:, None, None]
        big_h = inner[:, None, None]
        big = length[:, :, None]

        def pt(su: torch.Tensor, sv: torch.Tensor) -> torch.Tensor:
            return u * su + v * sv

        def seg(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
            return torch.cat([p, q], dim=-1)

        n_on, n_a, n_b, n_d = (lay[n] for n in ("notch_on", "notch_a", "notch_b", "notch_depth"))
        end_l = torch.where(n_on[..., 0], n_a[..., 0], length)[..., None]
        end_r = torch.where(n_on[..., 1], n_a[..., 1], length)[..., None]
        left = seg(pt(big_h, h), pt(end_l, h))
        right = seg(pt(big_h, -h), pt(end_r, -h))
        end = seg(pt(big, -h), pt(big, h))
        side = seg(pt(big_h, -big_h), pt(big_h, big_h))
        first = torch.where(any_arm[..., None], left, side)
        segs = [first, right, end]
        masks = [torch.ones_like(any_arm), any_arm, any_arm]
        hall = any_arm & (inner[:, None] > half[:, None] + 1e-3)
        segs += [seg(pt(big_h, h), pt(big_h, big_h)), seg(pt(big_h, -big_h), pt(big_h, -h))]
        masks += [hall, hall]
        for i, sign in enumerate((1.0, -1.0)):
            na, nb = n_a[..., i : i + 1], n_b[..., i : i + 1]
            lat, back = sign * h, sign * (h + n_d[..., i : i + 1])
            segs += [seg(pt(nb, lat), pt(big, lat)), seg(pt(na, lat), pt(na, back))]
            segs += [seg(pt(nb, lat), pt(nb, back)), seg(pt(na, back), pt(nb, back))]
            masks += [n_on[..., i]] * 4
        p_on = lay["pass_on"]
        s, ell = lay["pass_s"][..., None], lay["pass_len"][..., None]
        lo = lay["pass_c"][..., None] - lay["pass_width"][..., None] / 2
        hi = lo + lay["pass_width"][..., None]
        s1, s2 = s - ell / 2, s + ell / 2
        for sx in (s1, s2):  # the cross walls on both faces, without a zero-length piece
            segs += [seg(pt(sx, -h), pt(sx, lo)), seg(pt(sx, hi), pt(sx, h))]
            masks += [p_on & (lo[..., 0] > -half[:, None] + 1e-3), p_on & (hi[..., 0] < half[:, None] - 1e-3)]
        segs += [seg(pt(s1, lo), pt(s2, lo)), seg(pt(s1, hi), pt(s2, hi))]
        masks += [p_on, p_on]
        k = any_arm.shape[0]
        base = torch.stack(segs[:3], dim=2).reshape(k, 12, 4)
        base_mask = torch.stack(masks[:3], dim=2).reshape(k, 12)
        extra = torch.stack(segs[3:], dim=2).reshape(k, 4 * BUILDING_SEGMENTS, 4)
        extra_mask = torch.stack(masks[3:], dim=2).reshape(k, 4 * BUILDING_SEGMENTS)
        return torch.cat([base, extra], dim=1), torch.cat([base_mask, extra_mask], dim=1)

    def _furniture_halves(
        self, k: int, cand: int, chair: torch.Tensor, gen: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Half-extents (along the wall, across it) [k, cand] of furniture for a slot that is a chair where
        ``chair`` [k] (a circle: both its radius), else of a box kind drawn per candidate from the bed, cart
        and desk weights (so that a narrow corridor still finds a piece that leaves ``min_gap``)."""
        bl = self.wcfg.building
        shape = (k, cand)
        along = torch.stack(
            [_uniform(gen, shape, *getattr(bl, f"{n}_size")) / 2 for n in ("bed", "cart", "desk")]
            + [_uniform(gen, shape, *bl.chair_radius)],
            dim=0,
        )
        lat = torch.stack([_uniform(gen, shape, *getattr(bl, f"{n}_width")) / 2 for n in ("bed", "cart", "desk")])
        lat = torch.cat([lat, along[3:]], dim=0)
        box_w = torch.tensor(bl.furniture_weights[:3], dtype=torch.float32)
        kind = torch.full(shape, FURNITURE.index("chair"), dtype=torch.long)
        if float(box_w.sum()) > 0:
            drawn = torch.multinomial(box_w, k * cand, replacement=True, generator=gen).reshape(shape)
            kind = torch.where(chair[:, None], kind, drawn)
        idx = kind[None]
        return along.gather(0, idx)[0], lat.gather(0, idx)[0]

    def _apart_on_arm(
        self,
        d: torch.Tensor,
        lateral: torch.Tensor,
        along: torch.Tensor,
        h_along: torch.Tensor,
        h_lat: torch.Tensor,
        centers: torch.Tensor,
        dirs: torch.Tensor,
        halves: torch.Tensor,
        placed: torch.Tensor,
    ) -> torch.Tensor:
        """[k, cand] candidates that cannot seal their arm with an obstacle already placed ([k, j] tensors):
        on another arm; on the same wall and not overlapping (0.2 m apart along it: both leave ``min_gap`` at
        the opposite wall); or on opposite walls with ``min_gap`` between them across or along the arm. Less
        conservative than the plain corridors' bounding circles, so that furniture can line a wall."""
        min_gap = self.wcfg.min_gap
        u, v = _DIRS[dirs], _DIRS[(dirs + 1) % 4]  # [k, j, 2]
        p_al = (centers * u).sum(-1)[:, None]  # [k, 1, j]
        p_lat = (centers * v).sum(-1)[:, None]
        p_hal, p_hlat = halves[..., 0][:, None], halves[..., 1][:, None]
        along_gap = (along[..., None] - p_al).abs() - h_along[..., None] - p_hal  # [k, cand, j]
        across_gap = (lateral[..., None] - p_lat).abs() - h_lat[..., None] - p_hlat
        same_wall = (lateral[..., None] > 0) == (p_lat > 0)
        apart = (d[..., None] != dirs[:, None]) | (same_wall & (along_gap >= 0.2))
        apart |= (along_gap >= min_gap) | (across_gap >= min_gap)
        return (apart | ~placed[:, None]).all(-1)

    def _clear_of_features(
        self,
        lay: dict[str, torch.Tensor],
        d: torch.Tensor,
        along: torch.Tensor,
        side: torch.Tensor,
        h_along: torch.Tensor,
        h_lat: torch.Tensor,
        hb: torch.Tensor,
    ) -> torch.Tensor:
        """[k, cand] obstacle candidates that leave ``min_gap`` beside them, keep ``min_gap`` from a doorway's
        walls (room to line up with it) and do not stand in front of a notch of their wall."""
        w = self.wcfg
        k = d.shape[0]

        def at(name: str, extra: tuple[int, ...] = ()) -> torch.Tensor:
            t = lay[name]
            if extra:  # [k, 4, 2]: the side the candidate stands at (side +1 -> 0, -1 -> 1)
                t = t.reshape(k, 8).gather(1, 2 * d + (side < 0).long())
                return t
            return t.gather(1, d)

        ok = 2 * hb - 2 * h_lat >= w.min_gap
        ok &= along + h_along <= at("length") - w.end_margin  # a long piece on a short arm: not into its end
        p_far = at("pass_len") / 2 + h_along + w.min_gap
        ok &= ~at("pass_on") | ((along - at("pass_s")).abs() > p_far)
        n_on, n_a, n_b = at("notch_on", (2,)), at("notch_a", (2,)), at("notch_b", (2,))
        ok &= ~n_on | (along + h_along + 0.1 < n_a) | (along - h_along - 0.1 > n_b)
        return ok

    def _building_pedestrians(
        self,
        has_arm: torch.Tensor,
        half: torch.Tensor,
        length: torch.Tensor,
        start: torch.Tensor,
        goal: torch.Tensor,
        blobs: torch.Tensor,
        lay: dict[str, torch.Tensor],
        gen: torch.Generator,
    ) -> dict[str, torch.Tensor]:
        """Routes arm point -> (doorway) -> junction -> (doorway) -> arm point, 7 waypoints: a route that ends
        beyond a doorway passes through its opening (a waypoint 0.4 m before and after it), otherwise the two
        doorway waypoints lie on the straight legs. Then the scripted encounters of :class:`EncounterConfig`:
        head-on (slot 0), crossing (slot 2), pauses at the junction, start delays and walking pairs."""
        pc, w, en = self.cfg.pedestrians, self.wcfg, self.cfg.pedestrians.encounters
        k, p, cand, nw = has_arm.shape[0], pc.max_count, 32, BUILDING_WAYPOINTS
        inner, a, b, sa, sb = (lay[n] for n in ("inner", "a", "b", "sa", "sb"))
        radius = _uniform(gen, (k, p), *pc.radius)
        speed = _uniform(gen, (k, p), *pc.speed)
        wait = _uniform(gen, (k, p), *pc.wait_time)
        n_ped = torch.randint(pc.count[0], pc.count[1] + 1, (k,), generator=gen)
        mask = torch.arange(p)[None, :] < n_ped[:, None]
        free = (half[:, None, None] - radius[..., None] - 0.05).clamp(min=0.0)  # [k, p, 1]
        p_on, p_s, p_l, p_c = (lay[n] for n in ("pass_on", "pass_s", "pass_len", "pass_c"))

        def per_arm(t: torch.Tensor, d: torch.Tensor) -> torch.Tensor:  # [k, 4] at directions d [k, ...]
            return t.gather(1, d.reshape(k, -1)).reshape(d.shape)

        def endpoint() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            lat = _uniform(gen, (k, p, cand), -1.0, 1.0) * pc.lateral_offset * free
            xy, d, along, _ = self._arm_points(has_arm, half, length, (k, p, cand), radius[..., None], lat, gen, inner)
            dist = torch.linalg.vector_norm(xy[:, :, :, None] - blobs[:, None, None, :, :2], dim=-1)
            clear = (dist > blobs[:, None, None, :, 2] + radius[..., None, None] + 0.15).all(dim=-1)
            near_door = (along - per_arm(p_s, d)).abs() <= per_arm(p_l, d) / 2 + radius[..., None] + 0.3
            door_ok = ~(per_arm(p_on, d) & near_door)
            pick = (2 * door_ok.float() + clear.float()).argmax(dim=-1, keepdim=True)  # out of doorways first
            return (
                xy.gather(2, pick[..., None].expand(k, p, 1, 2))[:, :, 0],
                d.gather(2, pick)[..., 0],
                along.gather(2, pick)[..., 0],
            )

        (e0, d0, al0), (e1, d1, al1) = endpoint(), endpoint()
        centre = _uniform(gen, (k, p, 2), -1.0, 1.0) * pc.lateral_offset * free
        scripted = torch.zeros(k, p, dtype=torch.bool)
        delay = torch.zeros(k, p)
        if en.start_delay[1] > 0:
            delay = _uniform(gen, (k, p), *en.start_delay)
        if en.head_on_prob > 0 and p > 0:  # slot 0 walks the robot's route from its goal to its start
            ho = (torch.rand(k, generator=gen) < en.head_on_prob) & mask[:, 0]
            e0[:, 0] = torch.where(ho[:, None], goal, e0[:, 0])
            e1[:, 0] = torch.where(ho[:, None], start[:, :2], e1[:, 0])
            d0[:, 0], al0[:, 0] = torch.where(ho, b, d0[:, 0]), torch.where(ho, sb, al0[:, 0])
            d1[:, 0], al1[:, 0] = torch.where(ho, a, d1[:, 0]), torch.where(ho, sa, al1[:, 0])
            scripted[:, 0] |= ho
            delay[:, 0] = torch.where(ho, 0.0, delay[:, 0])
        if en.crossing_prob > 0 and p > 2:  # slot 2 crosses the start arm's axis at the junction
            cr = (torch.rand(k, generator=gen) < en.crossing_prob) & mask[:, 2]
            any_arm, r2 = lay["any_arm"], radius[:, 2]
            ends, alongs = [], []
            for dc in ((a + 1) % 4, (a + 3) % 4):
                reach = torch.gather(length, 1, dc[:, None])[:, 0] - w.end_margin - r2
                before_door = torch.gather(p_s - p_l / 2, 1, dc[:, None])[:, 0] - r2 - 0.4
                reach = torch.where(torch.gather(p_on, 1, dc[:, None])[:, 0], before_door, reach)
                ext = torch.where(torch.gather(any_arm, 1, dc[:, None])[:, 0], reach, inner - r2 - 0.1)
                ends.append(_DIRS[dc] * ext[:, None])
                alongs.append((dc, ext))
            e0[:, 2] = torch.where(cr[:, None], ends[0], e0[:, 2])
            e1[:, 2] = torch.where(cr[:, None], ends[1], e1[:, 2])
            d0[:, 2], al0[:, 2] = torch.where(cr, alongs[0][0], d0[:, 2]), torch.where(cr, alongs[0][1], al0[:, 2])
            d1[:, 2], al1[:, 2] = torch.where(cr, alongs[1][0], d1[:, 2]), torch.where(cr, alongs[1][1], al1[:, 2])
            centre[:, 2] = torch.where(cr[:, None], torch.zeros(k, 2), centre[:, 2])
            # reach the junction when a robot at robot_speed would (the start's distance along its arm)
            meet = (sa / en.robot_speed - alongs[0][1] / speed[:, 2]).clamp(min=0.0)
            delay[:, 2] = torch.where(cr, meet, delay[:, 2])
            scripted[:, 2] |= cr

        def via(e: torch.Tensor, d: torch.Tensor, al: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            s_, l_, c_ = per_arm(p_s, d), per_arm(p_l, d), per_arm(p_c, d)
            beyond = per_arm(p_on, d) & (al > s_)
            ua, va = _DIRS[d], _DIRS[(d + 1) % 4]
            out_pt = ua * (s_ + l_ / 2 + 0.4)[..., None] + va * c_[..., None]
            in_pt = ua * (s_ - l_ / 2 - 0.4)[..., None] + va * c_[..., None]
            lin_a, lin_b = e + (centre - e) / 3, e + 2 * (centre - e) / 3
            m = beyond[..., None]
            return torch.where(m, out_pt, lin_a), torch.where(m, in_pt, lin_b), beyond

        qa0, qb0, x0 = via(e0, d0, al0)
        qa1, qb1, x1 = via(e1, d1, al1)
        route = torch.stack([e0, qa0, qb0, centre, qb1, qa1, e1], dim=2)  # [k, p, 7, 2]
        through_door = x0 | x1
        # Initial position: a random point of the route, away from the robot's start (scripted: the first end).
        leg = torch.randint(0, nw - 1, (k, p, cand), generator=gen)
        frac = torch.rand(k, p, cand, generator=gen)
        pa = route.gather(2, leg[..., None].expand(k, p, cand, 2))
        pb = route.gather(2, (leg + 1)[..., None].expand(k, p, cand, 2))
        pos = pa + frac[..., None] * (pb - pa)
        dist = torch.linalg.vector_norm(pos - start[:, None, None, :2], dim=-1)
        d_obs = torch.linalg.vector_norm(pos[:, :, :, None] - blobs[:, None, None, :, :2], dim=-1)
        clear = (d_obs > blobs[:, None, None, :, 2] + radius[..., None, None] + 0.05).all(dim=-1)
        far = dist > w.start_clearance + radius[..., None]
        score = 1e6 * clear.float() + 1e3 * far.float() + dist
        pick = score.argmax(dim=-1, keepdim=True)
        leg_p = torch.where(scripted, 0, leg.gather(2, pick)[..., 0])
        frac_p = torch.where(scripted, 0.0, frac.gather(2, pick)[..., 0])
        ped_start = torch.where(scripted[..., None], e0, pos.gather(2, pick[..., None].expand(k, p, 1, 2))[:, :, 0])
        start_wp = leg_p + 1
        pause = torch.zeros(k, p, nw)
        if en.pause_prob > 0:
            stops = torch.rand(k, p, generator=gen) < en.pause_prob
            pause[:, :, 3] = torch.where(stops, _uniform(gen, (k, p), *en.pause_time), 0.0)
        party = torch.full((k, p), -1, dtype=torch.long)
        if en.group_prob > 0:
            for i in range(p // 2):
                lead, comp = 2 * i, 2 * i + 1
                g = (torch.rand(k, generator=gen) < en.group_prob) & mask[:, lead] & mask[:, comp]
                g &= ~through_door[:, lead]  # a doorway is passed one at a time, not abreast
                gap = _uniform(gen, (k,), *en.group_spacing) * torch.where(
                    torch.rand(k, generator=gen) < 0.5, -1.0, 1.0
                )
                c_route = self._abreast(route[:, lead], d0[:, lead], d1[:, lead], gap, half - radius[:, comp] - 0.05)
                la, lb = (
                    c_route.gather(1, leg_p[:, lead, None, None].expand(k, 1, 2))[:, 0],
                    c_route.gather(1, (leg_p[:, lead] + 1)[:, None, None].expand(k, 1, 2))[:, 0],
                )
                c_start = la + frac_p[:, lead, None] * (lb - la)
                d_obs = torch.linalg.vector_norm(c_start[:, None] - blobs[..., :2], dim=-1)
                g &= (d_obs > blobs[..., 2] + radius[:, comp, None] + 0.05).all(-1)
                g &= torch.linalg.vector_norm(c_start - start[:, :2], dim=-1) > w.start_clearance + radius[:, comp]
                route[:, comp] = torch.where(g[:, None, None], c_route, route[:, comp])
                ped_start[:, comp] = torch.where(g[:, None], c_start, ped_start[:, comp])
                for t in (speed, wait, delay, start_wp):
                    t[:, comp] = torch.where(g, t[:, lead], t[:, comp])
                pause[:, comp] = torch.where(g[:, None], pause[:, lead], pause[:, comp])
                party[:, lead] = torch.where(g, i, party[:, lead])
                party[:, comp] = torch.where(g, i, party[:, comp])
        shares = pc.modes.shares()
        if max(shares) == 1.0:
            mode = torch.full((k, p), shares.index(1.0), dtype=torch.long)
        else:
            mode = draw_modes(pc.modes, torch.rand(k, p, generator=gen))
        return {
            "ped_route": route,
            "ped_route_len": torch.full((k, p), nw, dtype=torch.long),
            "ped_start": ped_start,
            "ped_start_wp": start_wp,
            "ped_speed": speed,
            "ped_radius": radius,
            "ped_wait": wait,
            "ped_pause": pause,
            "ped_start_delay": delay,
            "ped_mode": mode,
            "ped_party": party,
            "ped_mask": mask,
        }

    @staticmethod
    def _abreast(
        route: torch.Tensor, d0: torch.Tensor, d1: torch.Tensor, gap: torch.Tensor, limit: torch.Tensor
    ) -> torch.Tensor:
        """A companion's route [k, W, 2]: ``route`` offset ``gap`` [k] m to its left (miter joins), each waypoint
        kept within ``limit`` [k] of its arm's centreline (waypoints 0-2 on arm ``d0``, 4-6 on ``d1``, the
        junction waypoint 3 within the junction square of the corridor's width), so that no leg leaves the
        corridor."""
        leg = route[:, 1:] - route[:, :-1]
        n = torch.stack([-leg[..., 1], leg[..., 0]], dim=-1)
        n = n / torch.linalg.vector_norm(n, dim=-1, keepdim=True).clamp_min(1e-6)
        mid = n[:, :-1] + n[:, 1:]
        mid = mid / torch.linalg.vector_norm(mid, dim=-1, keepdim=True).clamp_min(1e-6)
        cos = (mid * n[:, 1:]).sum(-1, keepdim=True).clamp(min=0.5)
        normal = torch.cat([n[:, :1], mid / cos, n[:, -1:]], dim=1)
        out = route + gap[:, None, None] * normal
        lim = limit[:, None]
        for idx, d in ((slice(0, 3), d0), (slice(4, 7), d1)):
            v = _DIRS[(d + 1) % 4][:, None, :]  # [k, 1, 2] the arm's lateral axis
            lat = (out[:, idx] * v).sum(-1)
            out[:, idx] = out[:, idx] + v * (lat.clamp(-lim, lim) - lat)[..., None]
        out[:, 3] = torch.maximum(torch.minimum(out[:, 3], limit[:, None]), -limit[:, None])
        return out

    def route_check(self) -> bool:
        """Whether the env must check each world's goal with the planner and redraw the unreachable ones (the
        building layout; the plain corridors always leave a route, tests/test_worlds.py)."""
        return self.building


# --- world files ----------------------------------------------------------------------------------------


def _need(data: dict[str, Any], key: str, where: str) -> Any:
    if key not in data:
        raise WorldFileError(f"{where}: missing required field '{key}'")
    return data[key]


def _no_unknown(entry: dict[str, Any], allowed: set[str], field: str) -> None:
    unknown = sorted(set(entry) - allowed)
    if unknown:
        raise WorldFileError(f"{field}: unknown field(s) {unknown}; allowed: {sorted(allowed)}")


def _floats(value: Any, n: int, field: str) -> list[float]:
    try:
        out = [float(x) for x in value]
    except (TypeError, ValueError) as e:
        raise WorldFileError(f"{field}: expected a list of {n} numbers, got {value!r}") from e
    if len(out) != n or not all(math.isfinite(x) for x in out):
        raise WorldFileError(f"{field}: expected {n} finite numbers, got {value!r}")
    return out


@dataclass
class WorldSpec:
    """A parsed world file (see ``docs/worlds.md`` for the format)."""

    name: str
    segments: torch.Tensor  # [S, 4]
    circles: torch.Tensor  # [C, 3]
    routes: list[torch.Tensor]  # per pedestrian [W_i, 2]
    ped_speed: torch.Tensor  # [P]
    ped_radius: torch.Tensor  # [P]
    ped_wait: torch.Tensor  # [P]
    ped_group: list[str]  # per pedestrian, the density groups it belongs to ("" = always)
    tasks: torch.Tensor  # [T, 5] start x, y, yaw, goal x, y
    task_seed: torch.Tensor  # [T]
    task_group: list[str]
    bounds: tuple[float, float, float, float]
    # per pedestrian, the set of groups it is present in (empty = every task); ``group`` may list several
    ped_groups: list[tuple[str, ...]] = dataclasses.field(default_factory=list)
    # the optional ``densities`` block: name -> {pedestrians: stated count, description: ...}
    densities: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    # per pedestrian (empty lists = the defaults: mode from the config's mix, no pauses, no delay, alone)
    ped_mode: list[int] = dataclasses.field(default_factory=list)  # -1 = drawn from pedestrians.modes
    ped_pauses: list[torch.Tensor] = dataclasses.field(default_factory=list)  # [W_i] s at each waypoint
    ped_start_delay: list[float] = dataclasses.field(default_factory=list)  # s
    ped_party: list[str] = dataclasses.field(default_factory=list)  # walking-group label, "" = alone
    # the boxes as given (centre x, y, size length, width, yaw), for the inside-an-obstacle check of the tasks
    boxes: torch.Tensor = dataclasses.field(default_factory=lambda: torch.zeros(0, 5))

    @classmethod
    def load(cls, path: str | Path) -> WorldSpec:
        path = Path(path)
        if not path.is_file():
            raise WorldFileError(f"world file not found: {path}")
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            raise WorldFileError(f"{path}: not valid YAML: {e}") from e
        if not isinstance(data, dict):
            raise WorldFileError(f"{path}: top level must be a mapping with 'segments', 'tasks', ...")
        return cls.from_dict(data, where=str(path))

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "world") -> WorldSpec:
        known = {"name", "segments", "boxes", "circles", "pedestrians", "tasks", "description", "densities"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise WorldFileError(f"{where}: unknown field(s) {unknown}; allowed: {sorted(known)}")
        segs = [_floats(s, 4, f"segments[{i}]") for i, s in enumerate(data.get("segments") or [])]
        seg_t = torch.tensor(segs, dtype=torch.float32).reshape(-1, 4)
        n_listed = seg_t.shape[0]
        box_list, box_rows = [], []
        for i, bx in enumerate(data.get("boxes") or []):
            f = f"boxes[{i}]"
            if not isinstance(bx, dict):
                raise WorldFileError(f"{f}: expected a mapping with center, size, yaw")
            _no_unknown(bx, {"center", "size", "yaw"}, f)
            c = _floats(_need(bx, "center", f), 2, f + ".center")
            s = _floats(_need(bx, "size", f), 2, f + ".size")
            if min(s) <= 0:
                raise WorldFileError(f"{f}.size: both sides must be > 0, got {s}")
            yaw = _floats([bx.get("yaw", 0.0)], 1, f + ".yaw")[0]
            box_list.append(box_segments(torch.tensor(c), torch.tensor(s) / 2, torch.tensor(yaw)))
            box_rows.append([*c, *s, yaw])
        if box_list:
            seg_t = torch.cat([seg_t, torch.cat(box_list, dim=0)], dim=0)
        if seg_t.shape[0] == 0:
            raise WorldFileError(f"{where}: 'segments' (or 'boxes'): a world needs at least one wall")
        world_checks.check_segments(seg_t, n_listed)
        circ = [_floats(c, 3, f"circles[{i}]") for i, c in enumerate(data.get("circles") or [])]
        for i, c in enumerate(circ):
            if c[2] <= 0:
                raise WorldFileError(f"circles[{i}]: radius must be > 0, got {c[2]}")
        circ_t = torch.tensor(circ, dtype=torch.float32).reshape(-1, 3)
        routes, speed, radius, wait, group, groups = [], [], [], [], [], []
        modes, pauses, delays, parties = [], [], [], []
        ped_fields = {"route", "speed", "radius", "wait", "group", "mode", "pauses", "start_delay", "walking_group"}
        for i, p in enumerate(data.get("pedestrians") or []):
            f = f"pedestrians[{i}]"
            if not isinstance(p, dict):
                raise WorldFileError(f"{f}: expected a mapping with route, speed, radius")
            unknown_p = sorted(set(p) - ped_fields)
            if unknown_p:
                raise WorldFileError(f"{f}: unknown field(s) {unknown_p}; allowed: {sorted(ped_fields)}")
            pts = _need(p, "route", f)
            if not isinstance(pts, list) or len(pts) < 2:
                raise WorldFileError(f"{f}.route: needs at least 2 waypoints [x, y]")
            routes.append(torch.tensor([_floats(q, 2, f"{f}.route[{j}]") for j, q in enumerate(pts)]))
            sp = float(p.get("speed", 0.8))
            if not 0 < sp <= 3:
                raise WorldFileError(f"{f}.speed={sp} is outside the allowed range (0, 3]")
            rd = float(p.get("radius", 0.25))
            if not 0.05 <= rd <= 1:
                raise WorldFileError(f"{f}.radius={rd} is outside the allowed range [0.05, 1]")
            wt = float(p.get("wait", 0.0))
            if not 0 <= wt <= 600:
                raise WorldFileError(f"{f}.wait={wt} is outside the allowed range [0, 600]")
            speed.append(sp)
            radius.append(rd)
            wait.append(wt)
            md = p.get("mode")
            if md is not None and md not in PEDESTRIAN_MODES:
                raise WorldFileError(f"{f}.mode={md!r}: allowed: {list(PEDESTRIAN_MODES)} (or leave it out: the mix)")
            modes.append(-1 if md is None else PEDESTRIAN_MODES.index(md))
            n_wp = len(pts)
            pz = p.get("pauses")
            if pz is None:
                pause = [0.0] * n_wp
            else:
                pause = _floats(pz, n_wp, f"{f}.pauses")  # one per waypoint
                if not all(0 <= x <= 600 for x in pause):
                    raise WorldFileError(f"{f}.pauses={pause}: each must be in the allowed range [0, 600] s")
                if pause[0] or pause[-1]:
                    raise WorldFileError(f"{f}.pauses: the route ends pause 'wait' s; their entries must be 0")
            pauses.append(torch.tensor(pause, dtype=torch.float32))
            sd = float(p.get("start_delay", 0.0))
            if not (math.isfinite(sd) and 0 <= sd <= 600):
                raise WorldFileError(f"{f}.start_delay={sd} is outside the allowed range [0, 600] s")
            delays.append(sd)
            parties.append(str(p.get("walking_group", "") or ""))
            g = p.get("group", "")
            if isinstance(g, (list, tuple)):
                if not g or not all(isinstance(x, str) and x for x in g):
                    raise WorldFileError(f"{f}.group: a list of group names must be non-empty strings, got {g!r}")
                names = tuple(g)
            else:
                names = (str(g),) if str(g) else ()
            group.append(",".join(names))
            groups.append(names)
        world_checks.check_routes(routes, seg_t, circ_t, n_listed)
        for label in sorted(set(parties) - {""}):
            members = [i for i, x in enumerate(parties) if x == label]
            if len(members) < 2:
                raise WorldFileError(f"pedestrians[{members[0]}].walking_group={label!r} has no other member")
        tasks, seeds, tgroup = [], [], []
        for i, t in enumerate(_need(data, "tasks", where) or []):
            f = f"tasks[{i}]"
            if not isinstance(t, dict):
                raise WorldFileError(f"{f}: expected a mapping with start [x, y, yaw] and goal [x, y]")
            _no_unknown(t, {"start", "goal", "seed", "group"}, f)
            st = _floats(_need(t, "start", f), 3, f + ".start")
            gl = _floats(_need(t, "goal", f), 2, f + ".goal")
            tasks.append(st + gl)
            seed = t.get("seed", i)
            if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**62:
                raise WorldFileError(f"{f}.seed={seed!r}: expected an integer in [0, 2**62)")
            seeds.append(seed)
            tgroup.append(str(t.get("group", "")))
        if not tasks:
            raise WorldFileError(f"{where}: 'tasks' must list at least one start-goal task")
        world_checks.check_unique_seeds(seeds)
        densities = _densities(data.get("densities"), groups, tgroup, where)
        pts = [seg_t[:, :2], seg_t[:, 2:]]
        all_pts = torch.cat(pts, dim=0)
        lo = all_pts.min(dim=0).values
        hi = all_pts.max(dim=0).values
        return cls(
            name=str(data.get("name", Path(where).stem)),
            segments=seg_t,
            circles=circ_t,
            routes=routes,
            ped_speed=torch.tensor(speed, dtype=torch.float32),
            ped_radius=torch.tensor(radius, dtype=torch.float32),
            ped_wait=torch.tensor(wait, dtype=torch.float32),
            ped_group=group,
            tasks=torch.tensor(tasks, dtype=torch.float32),
            task_seed=torch.tensor(seeds, dtype=torch.long),
            task_group=tgroup,
            bounds=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
            ped_groups=groups,
            densities=densities,
            ped_mode=modes,
            ped_pauses=pauses,
            ped_start_delay=delays,
            ped_party=parties,
            boxes=torch.tensor(box_rows, dtype=torch.float32).reshape(-1, 5),
        )


def _densities(
    block: Any, ped_groups: list[tuple[str, ...]], task_groups: list[str], where: str
) -> dict[str, dict[str, Any]]:
    """Validate the optional ``densities`` block against the pedestrians' and tasks' groups.

    When present, every task group and every pedestrian group must be one of its names, and a stated
    ``pedestrians`` count must equal the number of pedestrians present in tasks of that density.
    """
    if block is None:
        return {}
    if not isinstance(block, dict) or not block:
        raise WorldFileError(f"{where}: 'densities' must map density names to {{pedestrians: N, description: ...}}")
    out: dict[str, dict[str, Any]] = {}
    for name, entry in block.items():
        f = f"densities.{name}"
        entry = entry or {}
        if not isinstance(entry, dict):
            raise WorldFileError(f"{f}: expected a mapping with 'pedestrians' and/or 'description'")
        unknown = sorted(set(entry) - {"pedestrians", "description"})
        if unknown:
            raise WorldFileError(f"{f}: unknown field(s) {unknown}; allowed: ['description', 'pedestrians']")
        present = sum(1 for g in ped_groups if not g or str(name) in g)
        if "pedestrians" in entry:
            n = entry["pedestrians"]
            if isinstance(n, bool) or not isinstance(n, int) or n < 0:
                raise WorldFileError(f"{f}.pedestrians: expected a non-negative integer, got {n!r}")
            if n != present:
                raise WorldFileError(f"{f}.pedestrians={n} but {present} pedestrians are present in that density")
        out[str(name)] = {"pedestrians": present, "description": str(entry.get("description", ""))}
    for i, g in enumerate(ped_groups):
        bad = [x for x in g if x not in out]
        if bad:
            raise WorldFileError(f"pedestrians[{i}].group {bad} is not a density; densities: {sorted(out)}")
    for i, g in enumerate(task_groups):  # type: ignore[assignment]  # a task's group is one name
        if g not in out:
            raise WorldFileError(f"tasks[{i}].group={g!r} is not a density; densities: {sorted(out)}")
    return out


@dataclass
class FileWorld:
    """One fixed map from a world file; each reset picks a task (``task_id`` if given, else at random).

    Pedestrians start at the first waypoint of their route; a pedestrian whose ``group`` is set (a name or a
    list of names) is present only in tasks of those groups (how the benchmark expresses crowd densities).
    """

    cfg: EnvConfig
    spec: WorldSpec

    def __post_init__(self) -> None:
        sp = self.spec
        p = len(sp.routes)
        self._w = max([len(r) for r in sp.routes], default=2)
        self._route = torch.zeros(p, self._w, 2)
        self._route_len = torch.full((p,), 2, dtype=torch.long)
        for i, r in enumerate(sp.routes):
            self._route[i, : len(r)] = r
            self._route[i, len(r) :] = r[-1]
            self._route_len[i] = len(r)
        groups = sorted(set(sp.task_group))
        # presence[t, p]: pedestrian p exists in task t
        self._presence = torch.tensor(
            [[not g or tg in g for g in self._ped_groups()] for tg in sp.task_group], dtype=torch.bool
        ).reshape(len(sp.task_group), p)
        self._groups = groups
        self._pause = torch.zeros(p, self._w)
        for i, pz in enumerate(sp.ped_pauses):
            self._pause[i, : len(pz)] = pz
        self._delay = torch.tensor(sp.ped_start_delay or [0.0] * p, dtype=torch.float32).reshape(p)
        labels = sorted(set(sp.ped_party) - {""})
        self._party = torch.tensor(
            [labels.index(x) if x else -1 for x in (sp.ped_party or [""] * p)], dtype=torch.long
        ).reshape(p)
        self._modes = self._mode_table()
        self._check_tasks()
        res, (rows, cols) = self.cfg.planner.resolution, self.cfg.planner.size
        width, height = sp.bounds[2] - sp.bounds[0], sp.bounds[3] - sp.bounds[1]
        if width + 1.0 > cols * res or height + 1.0 > rows * res:
            raise WorldFileError(
                f"world '{sp.name}' spans {width:.1f} x {height:.1f} m but the planner grid covers "
                f"{cols * res:.1f} x {rows * res:.1f} m: raise planner.size or planner.resolution"
            )
        origin = (sp.bounds[0] - 0.5, sp.bounds[1] - 0.5)  # as sample() gives the planner
        world_checks.check_reachable(sp.tasks, sp.segments, sp.circles, origin, self.cfg)

    def _mode_table(self) -> torch.Tensor:
        """[T, P] mode codes: a pedestrian's ``mode`` if the file fixes it, else a draw from the config's mix
        with the task's seed (fixed per task, so every evaluation seed meets the same pedestrians)."""
        sp, mix = self.spec, self.cfg.pedestrians.modes
        p, t = len(sp.routes), self.num_tasks
        fixed = torch.tensor(sp.ped_mode or [-1] * p, dtype=torch.long).reshape(1, p).expand(t, p)
        u = torch.empty(t, p, dtype=torch.float64)
        for i, seed in enumerate(sp.task_seed.tolist()):  # a world file's tasks: once, at load
            u[i] = torch.rand(
                p, generator=torch.Generator().manual_seed(7919 * int(seed) + 104729), dtype=torch.float64
            )
        return torch.where(fixed >= 0, fixed, draw_modes(mix, u))

    def _ped_groups(self) -> list[tuple[str, ...]]:
        sp = self.spec
        if len(sp.ped_groups) == len(sp.ped_group):
            return sp.ped_groups
        return [tuple(g.split(",")) if g else () for g in sp.ped_group]  # a spec built by hand

    def _check_tasks(self) -> None:
        """Every start and goal is in free space, collision-free and apart, and no pedestrian starts on a task's
        start (the reachability of the goals: :func:`world_checks.check_reachable`)."""
        sp = self.spec
        world_checks.check_task_points(sp.tasks, sp.boxes, sp.circles, self.cfg.goal_tolerance)
        need = self.cfg.collision_distance
        for name, pts in (("start", sp.tasks[:, :2]), ("goal", sp.tasks[:, 3:5])):
            d = distance_to_segments(pts[None], sp.segments[None], torch.ones(1, self.num_segments, dtype=torch.bool))
            dmin = d.amin(-1)[0]
            if self.num_circles:
                dc = distance_to_circles(pts[None], sp.circles[None], torch.ones(1, self.num_circles, dtype=torch.bool))
                dmin = torch.minimum(dmin, dc.amin(-1)[0])
            bad = (dmin <= need).nonzero().flatten().tolist()
            if bad:
                i = bad[0]
                raise WorldFileError(
                    f"tasks[{i}].{name} {pts[i].tolist()} is {float(dmin[i]):.3f} m from the geometry; it must be "
                    f"more than collision_distance={need} m"
                )
        for j, route in enumerate(self._route):
            d = torch.linalg.vector_norm(sp.tasks[:, :2] - route[0], dim=-1) - sp.ped_radius[j]
            bad = ((d <= need + 0.3) & self._presence[:, j]).nonzero().flatten().tolist()
            if bad:
                raise WorldFileError(
                    f"pedestrians[{j}].route[0] (its start) is within {need + 0.3:.2f} m of tasks[{bad[0]}].start"
                )

    @property
    def num_segments(self) -> int:
        return self.spec.segments.shape[0]

    @property
    def num_circles(self) -> int:
        return self.spec.circles.shape[0]

    @property
    def num_pedestrians(self) -> int:
        return len(self.spec.routes)

    @property
    def num_waypoints(self) -> int:
        return self._w

    @property
    def num_tasks(self) -> int:
        return self.spec.tasks.shape[0]

    def sample(self, k: int, gen: torch.Generator, task_id: torch.Tensor | None = None) -> TensorDict:
        sp = self.spec
        if task_id is None:
            task_id = torch.randint(0, self.num_tasks, (k,), generator=gen)
        task_id = task_id.to(torch.long).reshape(k)
        if (task_id >= self.num_tasks).any() or (task_id < -1).any():
            bad = task_id[(task_id >= self.num_tasks) | (task_id < -1)].tolist()
            raise ValueError(
                f"task_id {bad} out of range: world '{sp.name}' has tasks 0..{self.num_tasks - 1} (-1: draw one)"
            )
        if (task_id < 0).any():  # -1 = no request: draw those (only then, so explicit tasks draw nothing)
            drawn = torch.randint(0, self.num_tasks, (k,), generator=gen)
            task_id = torch.where(task_id < 0, drawn, task_id)
        task = sp.tasks[task_id]
        p = self.num_pedestrians
        origin = torch.tensor([sp.bounds[0] - 0.5, sp.bounds[1] - 0.5]).expand(k, 2).clone()
        return TensorDict(
            {
                "segments": sp.segments.expand(k, -1, -1).clone(),
                "seg_mask": torch.ones(k, self.num_segments, dtype=torch.bool),
                "circles": sp.circles.expand(k, -1, -1).clone(),
                "circ_mask": torch.ones(k, self.num_circles, dtype=torch.bool),
                "start": task[:, :3].clone(),
                "goal": task[:, 3:5].clone(),
                "origin": origin,
                "ped_route": self._route.expand(k, -1, -1, -1).clone(),
                "ped_route_len": self._route_len.expand(k, -1).clone(),
                "ped_start": self._route[:, 0].expand(k, -1, -1).clone(),
                "ped_start_wp": torch.ones(k, p, dtype=torch.long),
                "ped_speed": sp.ped_speed.expand(k, -1).clone(),
                "ped_radius": sp.ped_radius.expand(k, -1).clone(),
                "ped_wait": sp.ped_wait.expand(k, -1).clone(),
                "ped_pause": self._pause.expand(k, -1, -1).clone(),
                "ped_start_delay": self._delay.expand(k, -1).clone(),
                "ped_mode": self._modes[task_id].clone(),
                "ped_party": self._party.expand(k, -1).clone(),
                "ped_mask": self._presence[task_id].clone(),
                "task_id": task_id.clone(),
            },
            batch_size=[k],
        )


def make_generator(cfg: EnvConfig) -> ProceduralCorridors | FileWorld:
    """The world generator the config asks for: a world file if ``world_file`` is set, else procedural."""
    if cfg.world_file:
        path = Path(cfg.world_file)
        if not path.is_absolute() and not path.exists():
            packaged = Path(__file__).resolve().parent.parent / "worlds" / path.name
            if packaged.exists():
                path = packaged
        return FileWorld(cfg, WorldSpec.load(path))
    extent = 2 * (cfg.world.arm_length[1] + 0.5)
    res, (rows, cols) = cfg.planner.resolution, cfg.planner.size
    if extent > min(rows, cols) * res:
        raise ValueError(
            f"world.arm_length[1]={cfg.world.arm_length[1]} needs a planner grid of {extent:.1f} m but "
            f"planner.size * planner.resolution covers {min(rows, cols) * res:.1f} m"
        )
    return ProceduralCorridors(cfg)
