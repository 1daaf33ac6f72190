"""Typed, validated configuration of the simulator.

Every constant the simulator uses lives here, with the paper section it comes from or the reason it was
chosen where the paper leaves it open (see ``docs/simulator.md``). The Hydra group ``conf/env/`` mirrors
these dataclasses field by field; :func:`dugmr.config.from_dict` builds them from a plain mapping, rejecting
unknown fields and out-of-range values with a message that names the field and the allowed range. The reward
constants (:class:`dugmr.rewards.RewardConfig`) live beside the reward terms.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from dugmr.config import ConfigError, check_interval, check_range
from dugmr.rewards import RewardConfig


@dataclass
class RobotConfig:
    """TurtleBot3 Burger footprint and command limits (paper, Nominal Policy and Experimental Setup)."""

    radius: float = 0.089  # m, TurtleBot3 Burger footprint
    v_max: float = 0.22  # m/s, a_v in [-1, 1] maps linearly to [0, v_max]
    w_max: float = 2.84  # rad/s, a_w in [-1, 1] maps linearly to [-w_max, w_max]
    # Rate limits of the executed command. The paper gives none; we take the normalisers of its
    # regularisation term (Eq. nominal-regularization: |dv|/(0.60 dt), |dw|/(7.50 dt)) so that one
    # step of the largest feasible change costs exactly the term's weight.
    acc_v: float = 0.60  # m/s^2
    acc_w: float = 7.50  # rad/s^2

    def validate(self) -> None:
        check_range("robot.radius", self.radius, 0.0, 1.0, lo_open=True)
        check_range("robot.v_max", self.v_max, 0.0, 5.0, lo_open=True)
        check_range("robot.w_max", self.w_max, 0.0, 10.0, lo_open=True)
        check_range("robot.acc_v", self.acc_v, 0.0, 100.0, lo_open=True)
        check_range("robot.acc_w", self.acc_w, 0.0, 1000.0, lo_open=True)


@dataclass
class LidarConfig:
    """360-degree LiDAR modelled on the LDS-02 of the TurtleBot3 (0.16-8 m).

    Beam ``i`` points at angle ``i * 2 pi / num_beams`` in the robot frame (0 = forward, counter-clockwise).
    A beam whose true range is beyond ``range_max`` or below ``range_min``, or that is dropped, is invalid
    and reads ``+inf``. Noise std and dropout probability are sampled per episode from the intervals.
    """

    num_beams: int = 360
    range_min: float = 0.16  # m
    range_max: float = 8.0  # m
    noise_std: tuple[float, float] = (0.005, 0.02)  # m, Gaussian range noise, sampled per episode
    dropout: tuple[float, float] = (0.0, 0.03)  # probability a valid beam returns nothing, per episode

    def validate(self) -> None:
        if not 8 <= self.num_beams <= 4096:
            raise ConfigError(f"lidar.num_beams={self.num_beams} is outside the allowed range [8, 4096]")
        check_range("lidar.range_min", self.range_min, 0.0, 10.0)
        check_range("lidar.range_max", self.range_max, self.range_min, 100.0, lo_open=True)
        check_interval("lidar.noise_std", self.noise_std, 0.0, 1.0)
        check_interval("lidar.dropout", self.dropout, 0.0, 0.99)


PEDESTRIAN_MODES = ("reactive", "animated", "unaware")  # index = the mode code in the world state's ped_mode


@dataclass
class ModeMix:
    """Shares of the pedestrian behaviour modes (:data:`PEDESTRIAN_MODES`) for pedestrians whose mode the world
    does not fix (a world file's ``mode`` field fixes it). Each pedestrian draws its mode independently:
    procedural worlds at every reset, world files once per task from the task's seed (so the benchmark's tasks
    stay fixed across evaluation seeds).
    """

    reactive: float = 1.0
    animated: float = 0.0
    unaware: float = 0.0

    def shares(self) -> tuple[float, float, float]:
        return (self.reactive, self.animated, self.unaware)

    def validate(self) -> None:
        for name, v in zip(PEDESTRIAN_MODES, self.shares(), strict=True):
            check_range(f"pedestrians.modes.{name}", v, 0.0, 1.0)
        total = sum(self.shares())
        if abs(total - 1.0) > 1e-6:
            raise ConfigError(f"pedestrians.modes: the shares must sum to 1, got {total:g} ({self.shares()})")


@dataclass
class AnimatedConfig:
    """How an ``animated`` pedestrian perceives the robot (our model of the paper's Isaac Sim characters, which
    walk scripted routes and were never tuned to yield to a robot; the paper gives no parameters).

    The robot term of the social force (``A_r exp((r_i + r_R - d_iR) / B_r) w(phi) n``) acts only once the robot
    has stood inside the pedestrian's forward field of view (``|phi| <= fov / 2``, within ``view_range``) for
    ``reaction_delay`` seconds without a break, and then with ``robot_strength`` / ``robot_range`` instead of
    the reactive pedestrians' ``A_r`` / ``B_r``: people walking a route notice a robot late and step aside
    little. A robot behind or beside them is not avoided at all. With ``stop_distance`` > 0 a pedestrian that
    has noticed the robot also stops (preferred speed 0, so it brakes with the relaxation time ``tau``) while
    the robot stands on its way ahead (centre distance <= ``stop_distance``, within ``stop_angle`` about the
    direction to its next waypoint), and walks on once it is clear: scripted characters that halt for an
    obstacle in their path instead of squeezing past it. With ``notice_below_speed`` the robot is noticed
    only while it moves no faster than that (its executed linear speed, the sight timer restarting when it
    speeds up): walkers whose navigation treats a standing robot as an obstacle to route around but do not
    anticipate a moving one (a model of navigation-mesh characters, which avoid what the mesh marks as
    blocked; not a claim about Isaac Sim's internals). The benchmark's values come from the calibration of
    docs/calibration.md; these defaults are the uncalibrated model.
    """

    robot_strength: float = 1.0  # m/s^2, below the pedestrians' agent_strength (2.0)
    robot_range: float = 0.3  # m
    fov: float = 120.0  # deg, full angle of the forward field of view
    view_range: float = 4.0  # m, robot-centre distance within which it can be noticed
    reaction_delay: float = 0.5  # s of continuous sight before the pedestrian reacts
    # A pedestrian that has noticed the robot stops (preferred speed 0) while the robot stands on its way
    # ahead: within stop_distance (centre to centre) and stop_angle (full angle about the walking direction).
    stop_distance: float = 0.0  # m; 0 = never stops for the robot
    stop_angle: float = 60.0  # deg
    # The robot is noticed only while its executed speed |v| is at most this (m/s); 10 = at any speed.
    notice_below_speed: float = 10.0

    def validate(self) -> None:
        check_range("pedestrians.animated.robot_strength", self.robot_strength, 0.0, 100.0)
        check_range("pedestrians.animated.robot_range", self.robot_range, 0.0, 10.0, lo_open=True)
        check_range("pedestrians.animated.fov", self.fov, 0.0, 360.0)
        check_range("pedestrians.animated.view_range", self.view_range, 0.0, 100.0)
        check_range("pedestrians.animated.reaction_delay", self.reaction_delay, 0.0, 60.0)
        check_range("pedestrians.animated.stop_distance", self.stop_distance, 0.0, 100.0)
        check_range("pedestrians.animated.stop_angle", self.stop_angle, 0.0, 360.0)
        check_range("pedestrians.animated.notice_below_speed", self.notice_below_speed, 0.0, 100.0)


# Fields of AnimatedConfig / PedestrianConfig a procedural world may draw per pedestrian (AnimatedRanges,
# ReactiveRanges), with the allowed range of each (those of AnimatedConfig.validate / PedestrianConfig.validate).
ANIMATED_LIMITS: dict[str, tuple[float, float]] = {
    "robot_strength": (0.0, 100.0),
    "robot_range": (1e-3, 10.0),
    "fov": (0.0, 360.0),
    "view_range": (0.0, 100.0),
    "reaction_delay": (0.0, 60.0),
    "stop_distance": (0.0, 100.0),
    "stop_angle": (0.0, 360.0),
    "notice_below_speed": (0.0, 100.0),
}
REACTIVE_LIMITS: dict[str, tuple[float, float]] = {"robot_strength": (0.0, 100.0), "robot_range": (1e-3, 10.0)}


def _check_ranges(prefix: str, obj: Any, limits: dict[str, tuple[float, float]]) -> None:
    for name, (lo, hi) in limits.items():
        pair = getattr(obj, name)
        if pair is None:
            continue
        if not isinstance(pair, (list, tuple)) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in pair
        ):
            raise ConfigError(f"{prefix}.{name} must be null or a [low, high] pair of numbers, got {pair!r}")
        check_interval(f"{prefix}.{name}", pair, lo, hi)


@dataclass
class AnimatedRanges:
    """Per-pedestrian ranges of the animated pedestrians' perception (:class:`AnimatedConfig`, same field
    names): ``null`` = every pedestrian has the scalar of ``pedestrians.animated``; ``[low, high]`` = each
    pedestrian of a procedural world draws its own value uniformly at every reset (world files keep the
    scalars). All null by default: nothing is drawn and the simulation is what it was before this section.
    """

    robot_strength: tuple[float, float] | None = None  # m/s^2
    robot_range: tuple[float, float] | None = None  # m, > 0
    fov: tuple[float, float] | None = None  # deg
    view_range: tuple[float, float] | None = None  # m
    reaction_delay: tuple[float, float] | None = None  # s
    stop_distance: tuple[float, float] | None = None  # m
    stop_angle: tuple[float, float] | None = None  # deg
    notice_below_speed: tuple[float, float] | None = None  # m/s

    def validate(self) -> None:
        _check_ranges("pedestrians.animated_ranges", self, ANIMATED_LIMITS)

    def active(self) -> bool:
        return any(getattr(self, n) is not None for n in ANIMATED_LIMITS)


@dataclass
class ReactiveRanges:
    """Per-pedestrian ranges of the reactive pedestrians' robot term (``pedestrians.robot_strength`` /
    ``robot_range``), drawn like :class:`AnimatedRanges`; null = the scalar."""

    robot_strength: tuple[float, float] | None = None  # m/s^2
    robot_range: tuple[float, float] | None = None  # m, > 0

    def validate(self) -> None:
        _check_ranges("pedestrians.reactive_ranges", self, REACTIVE_LIMITS)

    def active(self) -> bool:
        return any(getattr(self, n) is not None for n in REACTIVE_LIMITS)


@dataclass
class EncounterConfig:
    """Scripted behaviour of procedural pedestrians (world files script their own: ``pauses``, ``start_delay``,
    ``walking_group`` in docs/worlds.md). Every probability defaults to 0, which draws nothing: the default
    corridors' pedestrians are what they were. ``conf/env/building.yaml`` turns them on.

    * pauses: a pedestrian stops ``pause_time`` s at the junction (someone who stops to talk or look);
    * start delays: a pedestrian stands up to ``start_delay`` s before walking (arrivals spread in time);
    * groups: slot ``2i + 1`` walks abreast of slot ``2i`` (``group_spacing`` apart, one speed, wait, pause and
      delay; the two do not repel each other), pairs on routes through a doorway excepted (they cannot
      pass it abreast);
    * head-on: slot 0 walks the robot's route from the goal's arm towards the start's (it meets the robot
      face to face, also in a doorway on the way);
    * crossing: slot 2 crosses the robot's route at the junction (across the start arm's axis), its start
      delayed so that it reaches the junction about when a robot at ``robot_speed`` would.
    """

    pause_prob: float = 0.0  # per pedestrian
    pause_time: tuple[float, float] = (1.0, 5.0)  # s
    start_delay: tuple[float, float] = (0.0, 0.0)  # s, drawn per pedestrian
    group_prob: float = 0.0  # per pair of slots (0, 1), (2, 3), ...
    group_spacing: tuple[float, float] = (0.55, 0.75)  # m, centre to centre beside each other
    head_on_prob: float = 0.0  # per world
    crossing_prob: float = 0.0  # per world
    robot_speed: float = 0.2  # m/s, to time a crossing (the trained policy's mean speed is about 0.21)

    def validate(self) -> None:
        p = "pedestrians.encounters."
        for name in ("pause_prob", "group_prob", "head_on_prob", "crossing_prob"):
            check_range(p + name, getattr(self, name), 0.0, 1.0)
        check_interval(p + "pause_time", self.pause_time, 0.0, 600.0)
        check_interval(p + "start_delay", self.start_delay, 0.0, 600.0)
        check_interval(p + "group_spacing", self.group_spacing, 0.1, 3.0)
        check_range(p + "robot_speed", self.robot_speed, 0.0, 5.0, lo_open=True)

    def active(self) -> bool:
        probs = (self.pause_prob, self.group_prob, self.head_on_prob, self.crossing_prob)
        return any(x > 0 for x in probs) or self.start_delay[1] > 0


@dataclass
class PedestrianConfig:
    """Social-force pedestrians (Helbing and Molnar 1995, exponential repulsion of Helbing et al. 2000).

    Accelerations in m/s^2: relaxation to the preferred velocity with time ``tau``, repulsion from other
    pedestrians, the robot, walls and static circles ``A * exp((r_sum - d) / B)`` with the anisotropic
    weight ``lambda + (1 - lambda)(1 + cos phi) / 2`` for agents (no weight for walls). Walls are also a hard
    constraint: a pedestrian is pushed back to its radius after each step, which cannot tunnel because
    ``max_speed * dt`` is kept below the smallest radius.
    """

    count: tuple[int, int] = (3, 5)  # pedestrians per world, inclusive (paper: three to five)
    max_count: int = 5  # padded slots per environment
    radius: tuple[float, float] = (0.20, 0.28)  # m, body radius
    speed: tuple[float, float] = (0.30, 0.90)  # m/s, preferred speed, sampled per pedestrian
    tau: float = 0.5  # s, relaxation time
    agent_strength: float = 2.0  # m/s^2, A for pedestrians and the robot
    agent_range: float = 0.3  # m, B for pedestrians and the robot
    anisotropy: float = 0.35  # lambda, weight of interactions behind the pedestrian
    evasion: float = 0.4  # sideways share of agent repulsion (breaks head-on deadlocks); 0 = plain model
    slide: float = 1.0  # tangential share of obstacle repulsion when walking into it (slide round, not stop)
    # How pedestrians avoid the robot: A_r (m/s^2; 0 = ignore it) and B_r (m). With the pedestrians' own
    # A = 2.0, B = 0.3 they brushed past a standing robot and hit it in 45 % of 60 s episodes (64 validation
    # tasks, seed 10007), which no policy of a 0.22 m/s robot can avoid; people give a robot a wider berth.
    # A_r = 4.0, B_r = 0.6: 1.6 % (the pursuit controller, which ignores pedestrians: SR 12.5 % -> 48 %).
    robot_strength: float = 4.0
    robot_range: float = 0.6
    wall_strength: float = 4.0  # m/s^2
    wall_range: float = 0.15  # m
    max_speed_factor: float = 1.3  # speed is capped at factor * preferred speed
    waypoint_tolerance: float = 0.4  # m, a waypoint counts as reached within this distance
    wait_time: tuple[float, float] = (0.0, 2.0)  # s, pause at the ends of a route before turning back
    lateral_offset: float = 0.35  # fraction of the half-free-width a route is offset from the centreline
    # Behaviour modes (docs/worlds.md): reactive = the social force above, robot included; animated = a scripted
    # walker that notices the robot late and little (AnimatedConfig); unaware = ignores the robot.
    modes: ModeMix = field(default_factory=ModeMix)
    animated: AnimatedConfig = field(default_factory=AnimatedConfig)
    # Procedural worlds only: per-pedestrian ranges of the animated perception and of the reactive robot term,
    # drawn at every reset (null = the scalars above for everyone).
    animated_ranges: AnimatedRanges = field(default_factory=AnimatedRanges)
    reactive_ranges: ReactiveRanges = field(default_factory=ReactiveRanges)
    # Procedural worlds only: pauses, start delays, walking pairs, head-on and crossing pedestrians.
    encounters: EncounterConfig = field(default_factory=EncounterConfig)

    def validate(self, dt: float) -> None:
        lo, hi = self.count
        if not (0 <= lo <= hi <= self.max_count):
            raise ConfigError(
                f"pedestrians.count={list(self.count)!r} must satisfy 0 <= low <= high <= "
                f"pedestrians.max_count={self.max_count}"
            )
        check_interval("pedestrians.radius", self.radius, 0.05, 1.0)
        check_interval("pedestrians.speed", self.speed, 0.0, 3.0)
        check_range("pedestrians.tau", self.tau, 0.0, 10.0, lo_open=True)
        check_range("pedestrians.agent_strength", self.agent_strength, 0.0, 100.0)
        check_range("pedestrians.agent_range", self.agent_range, 0.0, 10.0, lo_open=True)
        check_range("pedestrians.anisotropy", self.anisotropy, 0.0, 1.0)
        check_range("pedestrians.evasion", self.evasion, 0.0, 2.0)
        check_range("pedestrians.slide", self.slide, 0.0, 5.0)
        check_range("pedestrians.robot_strength", self.robot_strength, 0.0, 100.0)
        check_range("pedestrians.robot_range", self.robot_range, 0.0, 10.0, lo_open=True)
        check_range("pedestrians.wall_strength", self.wall_strength, 0.0, 100.0)
        check_range("pedestrians.wall_range", self.wall_range, 0.0, 10.0, lo_open=True)
        check_range("pedestrians.max_speed_factor", self.max_speed_factor, 1.0, 5.0)
        check_range("pedestrians.waypoint_tolerance", self.waypoint_tolerance, 0.01, 5.0)
        check_interval("pedestrians.wait_time", self.wait_time, 0.0, 600.0)
        check_range("pedestrians.lateral_offset", self.lateral_offset, 0.0, 1.0)
        self.modes.validate()
        self.animated.validate()
        self.animated_ranges.validate()
        self.reactive_ranges.validate()
        self.encounters.validate()
        step = self.speed[1] * self.max_speed_factor * dt
        if self.max_count and step >= self.radius[0]:
            raise ConfigError(
                f"pedestrians: max step {step:.3f} m (speed[1] * max_speed_factor * dt) must stay below "
                f"radius[0]={self.radius[0]} m so that no pedestrian can tunnel through a wall"
            )


FURNITURE = ("bed", "cart", "desk", "chair")  # index = the kind code of BuildingConfig.furniture_weights


@dataclass
class BuildingConfig:
    """What a building adds to the procedural corridors (docs/worlds.md "Building features"): doorways and
    narrow passages across an arm, furniture of realistic sizes along the walls, recesses and dead-end side
    branches in the side walls, short dead-end arms and open areas (halls) at the junction. Every
    probability defaults to 0 (and ``furniture_share`` to 0): a feature that is off draws no random numbers,
    so the default corridors stay what they were.

    Sizes are of common hospital and office furniture (a hospital bed about 2.0 x 0.9 m, a linen or
    medication cart 0.6-0.9 x 0.4-0.6 m, a desk 1.2-1.6 x 0.6-0.8 m, a chair a 0.2-0.3 m circle) and of
    doors (0.9-1.2 m clear width, the range of the issue; ADA's minimum clear width is 0.815 m).
    """

    # Doorways and narrow passages: per arm of the route (the robot's start and goal arms), a wall across
    # the arm with one opening; its depth is the wall's thickness for a door, up to a narrow passage.
    passage_prob: float = 0.0
    passage_width: tuple[float, float] = (0.9, 1.2)  # m, clear width of the opening
    passage_length: tuple[float, float] = (0.15, 1.5)  # m, along the arm: 0.15 a door in a wall, 1.5 a passage
    # Recesses (alcoves, door niches) and dead-end side branches: per side wall of a route arm, one notch.
    recess_prob: float = 0.0
    recess_width: tuple[float, float] = (1.0, 2.5)  # m, along the wall
    recess_depth: tuple[float, float] = (0.3, 1.0)  # m, into the wall
    dead_end_prob: float = 0.0  # a deeper, narrow notch: a side corridor that ends (the planner passes by)
    dead_end_width: tuple[float, float] = (0.9, 1.6)  # m
    dead_end_depth: tuple[float, float] = (1.5, 3.5)  # m
    # Per junction direction without an arm: a short arm that ends (the way straight on is a dead end).
    stub_arm_prob: float = 0.0
    stub_arm_length: tuple[float, float] = (1.5, 3.0)  # m beyond the junction's side
    # Open area at the junction: a square hall of this side instead of the corridor-wide junction.
    open_junction_prob: float = 0.0
    open_junction_size: tuple[float, float] = (3.0, 6.0)  # m, side of the hall (at least the corridor width)
    # Furniture: the share of obstacles drawn from the catalogue below (the rest: world.obstacle_size boxes
    # and circles), against a wall with the long side along it; never narrower than world.min_gap beside it.
    furniture_share: float = 0.0
    furniture_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)  # relative weights of FURNITURE kinds
    bed_size: tuple[float, float] = (1.9, 2.1)  # m, length; width 0.85-1.0 (bed_width)
    bed_width: tuple[float, float] = (0.85, 1.0)
    cart_size: tuple[float, float] = (0.6, 0.9)
    cart_width: tuple[float, float] = (0.4, 0.6)
    desk_size: tuple[float, float] = (1.2, 1.6)
    desk_width: tuple[float, float] = (0.6, 0.8)
    chair_radius: tuple[float, float] = (0.2, 0.3)

    def active(self) -> bool:
        """Whether any feature is on (the generator then uses the building layout)."""
        probs = (self.passage_prob, self.recess_prob, self.dead_end_prob, self.stub_arm_prob)
        return any(p > 0 for p in (*probs, self.open_junction_prob, self.furniture_share))

    def validate(self, world: ProceduralWorldConfig) -> None:
        p = "world.building."
        for name in ("passage_prob", "recess_prob", "dead_end_prob", "stub_arm_prob", "open_junction_prob"):
            check_range(p + name, getattr(self, name), 0.0, 1.0)
        check_range(p + "furniture_share", self.furniture_share, 0.0, 1.0)
        if self.recess_prob + self.dead_end_prob > 1.0 + 1e-9:
            raise ConfigError(
                f"{p}recess_prob + {p}dead_end_prob = {self.recess_prob + self.dead_end_prob:g}: one notch per "
                "side wall, so the two must sum to at most 1"
            )
        check_interval(p + "passage_width", self.passage_width, 0.5, 5.0)
        check_interval(p + "passage_length", self.passage_length, 0.05, 5.0)
        check_interval(p + "recess_width", self.recess_width, 0.3, 5.0)
        check_interval(p + "recess_depth", self.recess_depth, 0.1, 3.0)
        check_interval(p + "dead_end_width", self.dead_end_width, 0.5, 5.0)
        check_interval(p + "dead_end_depth", self.dead_end_depth, 0.3, 10.0)
        for name in ("recess_depth", "dead_end_depth"):
            if world.width[1] / 2 + getattr(self, name)[1] > world.arm_length[1]:
                raise ConfigError(
                    f"{p}{name}[1]={getattr(self, name)[1]} plus half of world.width[1] exceeds "
                    f"world.arm_length[1]={world.arm_length[1]} (the planner grid's extent)"
                )
        check_interval(p + "stub_arm_length", self.stub_arm_length, 0.5, 10.0)
        check_interval(p + "open_junction_size", self.open_junction_size, 0.5, 20.0)
        if len(self.furniture_weights) != len(FURNITURE) or any(w < 0 for w in self.furniture_weights):
            raise ConfigError(
                f"{p}furniture_weights={list(self.furniture_weights)!r}: one non-negative weight per kind "
                f"{list(FURNITURE)}"
            )
        if self.furniture_share > 0 and sum(self.furniture_weights) <= 0:
            raise ConfigError(f"{p}furniture_weights must not all be zero while {p}furniture_share > 0")
        for kind in ("bed", "cart", "desk"):
            check_interval(f"{p}{kind}_size", getattr(self, f"{kind}_size"), 0.1, 5.0)
            check_interval(f"{p}{kind}_width", getattr(self, f"{kind}_width"), 0.1, 5.0)
        check_interval(p + "chair_radius", self.chair_radius, 0.05, 2.0)
        if self.open_junction_prob > 0 and self.open_junction_size[1] / 2 + 2.0 > world.arm_length[1]:
            raise ConfigError(
                f"{p}open_junction_size[1]={self.open_junction_size[1]} leaves less than 2 m of arm beyond the "
                f"hall within world.arm_length[1]={world.arm_length[1]}"
            )
        if self.stub_arm_prob > 0 and world.width[1] / 2 + self.stub_arm_length[1] > world.arm_length[1]:
            raise ConfigError(
                f"{p}stub_arm_length[1]={self.stub_arm_length[1]} plus half of world.width[1] exceeds "
                f"world.arm_length[1]={world.arm_length[1]} (the planner grid's extent)"
            )


@dataclass
class ProceduralWorldConfig:
    """Procedural straight, L and T corridors (paper, Experimental Setup; widths and lengths are our choice).

    A world is a junction square at the origin with two (straight, L) or three (T) arms of one width.
    Boxes and circles stand against a wall, one per slot along an arm, so at least ``min_gap`` of free width
    always remains: obstacles never block the route. The robot starts on one arm and the goal lies on
    another, ``route_length`` apart along the centreline.
    """

    kinds: tuple[str, ...] = ("straight", "L", "T")
    kind_probs: tuple[float, ...] = (1.0, 1.0, 1.0)  # relative sampling weights of ``kinds``
    width: tuple[float, float] = (1.6, 3.0)  # m, corridor width
    arm_length: tuple[float, float] = (4.0, 8.0)  # m, from the junction centre to the arm's end wall
    obstacles: tuple[int, int] = (1, 4)  # static obstacles per world, inclusive
    max_obstacles: int = 4  # padded slots
    obstacle_size: tuple[float, float] = (0.15, 0.40)  # m, half-extent of a box or radius of a circle
    box_prob: float = 0.5  # probability an obstacle is a box (else a circle)
    min_gap: float = 0.70  # m, free width an obstacle always leaves
    end_margin: float = 0.6  # m, start, goal and obstacles keep this far from an arm's end wall
    route_length: tuple[float, float] = (3.0, 10.0)  # m, start-goal distance along the centreline
    start_clearance: float = 1.2  # m, no obstacle or pedestrian starts closer to the robot or goal
    start_yaw_noise: float = math.pi / 3  # rad, initial heading = route direction + U(-x, x)
    lateral_jitter: float = 0.2  # fraction of the half-free-width start and goal are offset laterally
    # Building features (docs/worlds.md "Building features"; conf/env/building.yaml turns them on). Each
    # default is "off" and then draws nothing: the corridors above, stream and layout unchanged.
    building: BuildingConfig = field(default_factory=BuildingConfig)

    def validate(self) -> None:
        allowed = {"straight", "L", "T"}
        if not self.kinds or any(k not in allowed for k in self.kinds):
            raise ConfigError(f"world.kinds={list(self.kinds)!r}: each must be one of {sorted(allowed)}")
        if len(self.kind_probs) != len(self.kinds) or any(p < 0 for p in self.kind_probs):
            raise ConfigError("world.kind_probs must give one non-negative weight per entry of world.kinds")
        if sum(self.kind_probs) <= 0:
            raise ConfigError("world.kind_probs must not all be zero")
        check_interval("world.width", self.width, 0.5, 20.0)
        check_interval("world.arm_length", self.arm_length, 1.0, 100.0)
        lo, hi = self.obstacles
        if not (0 <= lo <= hi <= self.max_obstacles):
            raise ConfigError(
                f"world.obstacles={list(self.obstacles)!r} must satisfy 0 <= low <= high <= "
                f"world.max_obstacles={self.max_obstacles}"
            )
        check_interval("world.obstacle_size", self.obstacle_size, 0.02, 5.0)
        check_range("world.box_prob", self.box_prob, 0.0, 1.0)
        check_range("world.min_gap", self.min_gap, 0.3, 20.0)
        check_range("world.end_margin", self.end_margin, 0.2, 10.0)
        check_interval("world.route_length", self.route_length, 0.5, 200.0)
        check_range("world.start_clearance", self.start_clearance, 0.0, 10.0)
        check_range("world.start_yaw_noise", self.start_yaw_noise, 0.0, math.pi)
        check_range("world.lateral_jitter", self.lateral_jitter, 0.0, 1.0)
        if self.width[0] - 2 * self.obstacle_size[1] < self.min_gap - 1e-9:
            raise ConfigError(
                f"world.width[0]={self.width[0]} leaves less than world.min_gap={self.min_gap} beside an "
                f"obstacle of size {self.obstacle_size[1]}: widen the corridor or shrink the obstacles"
            )
        if self.route_length[0] > 2 * (self.arm_length[0] - self.end_margin):
            raise ConfigError(
                f"world.route_length[0]={self.route_length[0]} cannot fit in two arms of length "
                f"world.arm_length[0]={self.arm_length[0]} (minus end_margin)"
            )
        self.building.validate(self)


@dataclass
class PlannerConfig:
    """Global path over the static geometry: shortest path on an 8-connected grid (Dijkstra), with a
    clearance cost so the path keeps to the middle of corridors; the local goal looks ahead along it.
    """

    resolution: float = 0.2  # m per planner cell
    size: tuple[int, int] = (96, 96)  # cells (rows, cols); worlds must fit in size * resolution
    # m, cells closer than this to geometry are blocked: above the 0.19 m collision distance, and small enough
    # that a world.min_gap passage keeps a row of free cells (min_gap >= 2 blocked_distance + resolution)
    blocked_distance: float = 0.25
    clearance_cost: float = 2.0  # extra cost per metre next to geometry, decaying with ``clearance_scale``
    clearance_scale: float = 0.4  # m
    lookahead: float = 1.5  # m, distance of the local goal along the path

    def validate(self) -> None:
        check_range("planner.resolution", self.resolution, 0.02, 2.0)
        if len(self.size) != 2 or min(self.size) < 8 or max(self.size) > 2048:
            raise ConfigError(f"planner.size={list(self.size)!r}: two integers in [8, 2048]")
        check_range("planner.blocked_distance", self.blocked_distance, 0.0, 5.0)
        check_range("planner.clearance_cost", self.clearance_cost, 0.0, 100.0)
        check_range("planner.clearance_scale", self.clearance_scale, 0.0, 10.0, lo_open=True)
        check_range("planner.lookahead", self.lookahead, self.resolution, 50.0)
        if self.blocked_distance < 0.71 * self.resolution:
            raise ConfigError(
                f"planner.blocked_distance={self.blocked_distance} must be >= 0.71 * planner.resolution "
                f"({0.71 * self.resolution:.3f}) so that no diagonal move hops across a wall"
            )


@dataclass
class EnvConfig:
    """Everything :class:`dugmr.sim.env.NavEnv` needs."""

    dt: float = 0.1  # s, control step (paper: 10 Hz)
    goal_tolerance: float = 0.25  # m, success radius (paper)
    collision_distance: float = 0.19  # m, robot centre to nearest surface (paper)
    max_steps: int = 600  # training timeout (60 s); the paper gives none for training, 200 s for the benchmark
    world_file: str | None = None  # a YAML world (see docs/worlds.md); None = procedural corridors
    # Compiled CPU kernels (ray casting, planner, pedestrian-wall forces): "auto" = numba on CPU when
    # installed; "torch" = the pure-torch reference (any device).
    backend: Literal["auto", "torch", "numba"] = "auto"
    # Procedural worlds (and their planner tables) are sampled this many at a time and handed out as episodes
    # start: one world at a time is mostly fixed Python overhead, which a batch shares. 1 = sample on demand.
    # Fixed-task worlds (benchmark YAML with a task id) are always built on demand.
    world_pool: int = 64
    robot: RobotConfig = field(default_factory=RobotConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    pedestrians: PedestrianConfig = field(default_factory=PedestrianConfig)
    world: ProceduralWorldConfig = field(default_factory=ProceduralWorldConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        check_range("env.dt", self.dt, 0.0, 1.0, lo_open=True)
        check_range("env.goal_tolerance", self.goal_tolerance, 0.0, 10.0, lo_open=True)
        check_range("env.collision_distance", self.collision_distance, self.robot.radius, 10.0)
        if not 1 <= self.max_steps <= 10_000_000:
            raise ConfigError(f"env.max_steps={self.max_steps} is outside the allowed range [1, 10000000]")
        if self.backend not in ("auto", "torch", "numba"):
            raise ConfigError(f"env.backend={self.backend!r} must be one of auto, torch, numba")
        if not 1 <= self.world_pool <= 4096:
            raise ConfigError(f"env.world_pool={self.world_pool} is outside the allowed range [1, 4096]")
        self.robot.validate()
        self.lidar.validate()
        self.pedestrians.validate(self.dt)
        self.world.validate()
        self.planner.validate()
        self.reward.validate()
        pl = self.planner
        need = 2 * pl.blocked_distance + pl.resolution
        bld = self.world.building
        if not self.world_file and bld.passage_prob > 0 and bld.passage_width[0] < need - 1e-9:
            raise ConfigError(
                f"world.building.passage_width[0]={bld.passage_width[0]} must be >= 2 * planner.blocked_distance "
                f"+ planner.resolution ({need:.2f}) or the planner may find no cell in a doorway"
            )
        if not self.world_file and self.world.min_gap < 2 * pl.blocked_distance + pl.resolution - 1e-9:
            raise ConfigError(
                f"world.min_gap={self.world.min_gap} must be >= 2 * planner.blocked_distance + planner.resolution "
                f"({2 * pl.blocked_distance + pl.resolution:.2f}) or the planner may find no cell in a gap"
            )


# Sections added after checkpoints were committed (checkpoints/), each with a default that reproduces the
# simulator before it existed: at that default they stay out of the config hash
# (dugmr.stages.common.config_hash), so a config without them and one with them at their defaults hash alike.
HASH_NEUTRAL_AT_DEFAULT: tuple[tuple[str, str, type], ...] = (
    ("world", "building", BuildingConfig),
    ("pedestrians", "encounters", EncounterConfig),
    ("pedestrians", "animated_ranges", AnimatedRanges),
    ("pedestrians", "reactive_ranges", ReactiveRanges),
)
# Single fields added the same way (section, subsection, field): at their dataclass default they are left out.
HASH_NEUTRAL_FIELDS_AT_DEFAULT: tuple[tuple[str, str, str, type], ...] = (
    ("pedestrians", "animated", "notice_below_speed", AnimatedConfig),
)


def hash_view(env: dict[str, Any]) -> dict[str, Any]:
    """``env`` (a resolved ``env`` mapping) without the :data:`HASH_NEUTRAL_AT_DEFAULT` sections that equal their
    defaults (lists and tuples compare alike) and the :data:`HASH_NEUTRAL_FIELDS_AT_DEFAULT` fields at theirs."""
    out = dict(env)
    for section, name, cls in HASH_NEUTRAL_AT_DEFAULT:
        node = out.get(section)
        if isinstance(node, dict) and name in node:
            default = json.loads(json.dumps(dataclasses.asdict(cls())))
            if json.loads(json.dumps(node[name])) == default:
                out[section] = {k: v for k, v in node.items() if k != name}
    for section, name, key, cls in HASH_NEUTRAL_FIELDS_AT_DEFAULT:
        node = out.get(section)
        if not isinstance(node, dict):
            continue
        sub = node.get(name)
        if isinstance(sub, dict) and key in sub and sub[key] == getattr(cls(), key):
            out[section] = {**node, name: {k: v for k, v in sub.items() if k != key}}
    return out
