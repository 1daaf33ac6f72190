"""Typed, validated configuration of the LiDAR tracker (clustering, association, Kalman filter).

Same conventions as :mod:`dugmr.sim.config`: every constant the tracker uses lives here with the reason for
its value; :func:`tracker_config` builds a :class:`TrackerConfig` from a plain mapping (a Hydra
``perception`` node), rejecting unknown fields and out-of-range values with a message that names the field.
The noise values were tuned with ``scripts/eval_tracking.py`` until the normalized estimation error squared
(NEES) of position and velocity was honest; ``docs/tracking.md`` records the measurement.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from dugmr.config import ConfigError, check_range, from_dict

# TrackerConfig fields that describe the sensor and the control step, not the tracker: make_env fills them in
# from the env it attaches the tracker to (dugmr.envs.make_tracker), so conf/perception/ does not set them and
# a config that does must agree with the env. They keep their defaults here for a tracker built by hand.
ENV_FIELDS = ("num_beams", "range_max", "dt")


@dataclass
class ClusterConfig:
    """Segmentation of one scan into clusters and the filters that keep pedestrian-like ones.

    Two consecutive valid returns (skipping at most ``max_gap_beams`` invalid beams between them) belong to
    the same cluster when their points are closer than the adaptive breakpoint threshold of Borges and Aldon
    (2004), ``D = r sin(dphi) / sin(lambda - dphi) + 3 sigma_r``, with ``r`` the nearer range, ``dphi`` the
    angle between the two beams and ``lambda`` the smallest incidence angle at which a surface still counts
    as continuous; ``min_break`` floors ``D`` so that range noise alone never splits a cluster.
    """

    lambda_deg: float = 20.0  # deg, incidence angle of the breakpoint detector (10 merged too many; 20 tuned)
    sigma_r: float = 0.02  # m, range noise std assumed by the detector (the simulator draws 0.005-0.02)
    min_break: float = 0.10  # m, the threshold never drops below this
    max_gap_beams: int = 1  # invalid beams a cluster may bridge (a dropout inside a pedestrian)
    min_points: int = 3  # fewer returns cannot tell an arc from a line
    max_points: int = 200  # a pedestrian 0.35 m away spans ~90 beams; more than this is a wall
    min_width: float = 0.05  # m, chord from the first to the last point
    max_width: float = 0.75  # m, a pedestrian's diameter (<= 0.56 m) plus noise and a partial neighbour
    # Walls and box faces are straight: the largest distance of a point from the chord must exceed
    # ``straight_abs`` and ``straight_rel`` times the chord. A pedestrian's visible arc is near a semicircle
    # (sagitta ~ half the chord); a line's deviation is noise (3 sigma ~ 0.06 m at the noisiest).
    # Below ``straight_min_width`` the test is skipped: a partial view of a pedestrian (an arc of chord w has
    # sagitta ~ w^2 / (8 rho), under 0.02 m for w < 0.25 m) is as straight as a wall within the range noise.
    straight_abs: float = 0.03  # m
    straight_rel: float = 0.12
    straight_min_width: float = 0.25  # m
    # Centre of a kept cluster. First guess: the visible arc's centroid lies in front of the body's centre
    # (for returns uniform across a circle of radius rho the mean depth is pi rho / 4 nearer), so the
    # centroid is pushed back along its bearing by ``pi / 4 * clip(chord / 2, radius_min, radius_max)``.
    # Then ``fit_iters`` Gauss-Newton steps fit a circle of radius ``fit_radius`` to the returns (a
    # partial view's chord says little about the body's size; a fixed radius does not care). A fit that
    # moves farther than ``fit_radius`` from the guess has diverged and is discarded. On the simulator's
    # pedestrians (radius 0.20-0.28 m) the fit halves the centre error (RMSE 0.072 -> 0.031 m).
    radius_min: float = 0.15  # m
    radius_max: float = 0.30  # m
    fit_radius: float = 0.24  # m, middle of the simulator's pedestrian radii
    fit_iters: int = 3
    # Groups: people walking side by side give one cluster of their merged silhouettes, too wide for one
    # person. A cluster whose chord lies in (split_min_width, split_max_width] is cut at its concave
    # junctions (split_marks): a beam whose range is the largest within +-split_window (m along the arc)
    # and exceeds the smallest range within split_reach on each side by split_prominence. Two touching
    # bodies give a junction 0.2-0.25 m deeper than their fronts, 0.1 m when they overlap by 0.1 m; one body's
    # convex arc has no interior maximum, and the prominence is 4 sigma_r of the noisiest scan. Each piece
    # then passes the usual filters, so a wall's pieces stay rejected (straight).
    split_min_width: float = 0.50  # m, above one pedestrian's chord in practice (<= 0.56 m only for r = 0.28)
    split_max_width: float = 2.50  # m, four people abreast
    split_prominence: float = 0.05  # m
    split_window: float = 0.15  # m
    split_reach: float = 0.35  # m
    split_min_piece: float = 0.15  # m, a cut leaves at least this chord on each side
    # A piece still wider than max_width after the junction cuts is cut into parts of about this chord
    # (the visible chord of one body, 2 x fit_radius): overlapping bodies, or far ones hit by a few beams.
    split_part_width: float = 0.48  # m
    # ... unless it bulges from its chord by this fraction of the chord: one round object (a semicircle
    # bulges 0.5, two people abreast ~0.25, three ~0.17), e.g. a pillar, stays whole (and is dropped).
    split_round_ratio: float = 0.28

    def validate(self) -> None:
        check_range("clustering.split_min_width", self.split_min_width, 0.0, 10.0)
        check_range("clustering.split_max_width", self.split_max_width, 0.0, 10.0)
        check_range("clustering.split_prominence", self.split_prominence, 0.0, 10.0, lo_open=True)
        check_range("clustering.split_window", self.split_window, 0.0, 10.0, lo_open=True)
        check_range("clustering.split_reach", self.split_reach, 0.0, 10.0, lo_open=True)
        check_range("clustering.split_min_piece", self.split_min_piece, 0.0, 10.0)
        check_range("clustering.split_part_width", self.split_part_width, 0.0, 10.0, lo_open=True)
        check_range("clustering.split_round_ratio", self.split_round_ratio, 0.0, 10.0)
        check_range("clustering.lambda_deg", self.lambda_deg, 1.0, 89.0)
        check_range("clustering.sigma_r", self.sigma_r, 0.0, 1.0)
        check_range("clustering.min_break", self.min_break, 0.0, 5.0)
        if not 0 <= self.max_gap_beams <= 16:
            raise ConfigError(f"clustering.max_gap_beams={self.max_gap_beams} is outside the allowed range [0, 16]")
        if not 1 <= self.min_points <= self.max_points:
            raise ConfigError(
                f"clustering.min_points={self.min_points} must satisfy 1 <= min_points <= "
                f"clustering.max_points={self.max_points}"
            )
        check_range("clustering.min_width", self.min_width, 0.0, 10.0)
        check_range("clustering.max_width", self.max_width, self.min_width, 10.0, lo_open=True)
        check_range("clustering.straight_abs", self.straight_abs, 0.0, 1.0)
        check_range("clustering.straight_rel", self.straight_rel, 0.0, 1.0)
        check_range("clustering.straight_min_width", self.straight_min_width, 0.0, 10.0)
        check_range("clustering.radius_min", self.radius_min, 0.0, 2.0)
        check_range("clustering.radius_max", self.radius_max, self.radius_min, 2.0)
        check_range("clustering.fit_radius", self.fit_radius, 0.0, 2.0, lo_open=True)
        if not 0 <= self.fit_iters <= 20:
            raise ConfigError(f"clustering.fit_iters={self.fit_iters} is outside the allowed range [0, 20]")


@dataclass
class KalmanConfig:
    """The IMM's Kalman models on (x, y, vx, vy) in the odometry frame, switched as a Markov chain: two
    constant-velocity models and two coordinated-turn models (:func:`dugmr.perception.tracking.model_set`).

    Process noise is discrete white acceleration (Bar-Shalom, Li and Kirubarajan 2001, sec. 6.3.3):
    ``Q = accel_std^2 G G^T`` per axis with ``G = [dt^2 / 2, dt]``, the same form as the acceleration prior
    of the paper's Eq. dugm-directional-variance. A quiet model (``accel_std``) and a manoeuvre model
    (``manoeuvre_accel_std``) share F and H; a track switches from the quiet to the manoeuvre model with
    probability ``manoeuvre_enter`` per scan and back with ``manoeuvre_leave``, and carries the posterior
    probability of the manoeuvre model: the interacting multiple model estimator (IMM; ibid. sec. 11.6.6,
    :mod:`dugmr.perception.kalman`). ``manoeuvre_accel_std = 0`` makes both models the quiet one (one
    constant-velocity filter). Measurement noise on a cluster centre is isotropic with
    ``std = meas_std + meas_std_per_m * range``: beam spacing, the centre-offset correction and partial
    views all grow with range. The part of the centre error that persists over scans is not in it but in
    ``centre_bias_std``, which only the reported covariance carries.
    """

    # Tuned with scripts/eval_tracking.py on the scripted situations (docs/tracking.md): with the circle fit
    # the centre error is ~0.03 m RMS. One constant-velocity filter at 0.6 m/s^2 lagged through turns and
    # stops (velocity NEES 6.5 in the turns, 3.7 in stop-and-go, 0.3 on straight walkers); the IMM with
    # 0.3 / 2.5 m/s^2 gives 2.1 and 1.4 there (velocity RMSE 0.31 -> 0.22 and 0.20 -> 0.15 m/s). A quiet
    # level of 0.2 scored the same on the scripted scenes but raised the procedural worlds' position NEES to
    # 3.4 (0.3: 3.1; floor 4); a higher manoeuvre level (3.0) was noisier in the crowd; enter / leave
    # 0.05 / 0.2 kept straight walkers in the manoeuvre model too often (crowd velocity RMSE 0.135).
    # With the turn models (issue 22's fourth pass, docs/tracking.md): quiet 0.15, manoeuvre 2.0, enter 0.01;
    # the turns take the manoeuvre model's part in the turns, so it can be entered less and be quieter.
    # Velocity NEES in the consistent band [1.48, 2.59] on 5 of the 10 scene and condition rows (2 with
    # 0.3 / 2.5 / 0.02 and no turn models), turns above 90 deg/s 7.7 -> 7.2, velocity RMSE 0.114 -> 0.108;
    # the straight walkers stay under-confident (walk 0.25) and the cut groups' position NEES rises 3.7 -> 4.0.
    accel_std: float = 0.15  # m/s^2, the quiet model
    manoeuvre_accel_std: float = 2.0  # m/s^2, the manoeuvre model; 0: off
    manoeuvre_enter: float = 0.01  # per scan, quiet -> manoeuvre
    manoeuvre_leave: float = 0.1  # per scan, manoeuvre -> quiet
    # Coordinated-turn models (Bar-Shalom, Li and Kirubarajan 2001, sec. 11.7; Li and Jilkov 2003): two more
    # models of the fixed turn rates +turn_rate and -turn_rate, linear in (x, y, vx, vy) for a fixed rate, so
    # the IMM's mixing stays exact. A straight walker's quiet model and a turning walker's turn model then
    # both fit within a scan or two, instead of one manoeuvre model that is entered for turns as well as for
    # stops (docs/tracking.md, "Fourth pass"). A track leaves the quiet model for each turn model with
    # probability turn_enter per scan and returns with turn_leave; the manoeuvre and the turn models do not
    # switch into each other directly. 0: off (the two constant-velocity models alone).
    turn_rate: float = 150.0  # deg/s
    turn_accel_std: float = 1.0  # m/s^2, white-acceleration process noise of the turn models
    turn_enter: float = 0.005  # per scan, quiet -> each turn model
    turn_leave: float = 0.1  # per scan, turn model -> quiet
    # The white part of the centre error is 0.004-0.015 m (scripted scenes; see centre_bias_std for the
    # rest). 0.02 + 0.003 / m described all of the error as white: the filter then smoothed what does not
    # average out and told the quiet and the manoeuvre model apart worse (velocity NEES 0.14 on straight
    # walkers, 8.9 in turns above 90 deg/s; 0.42 and 7.7 with these values). Smaller values (0.010 +
    # 0.001 / m, the isolated walkers' figure) followed the noisier centres of a cut group and of partial
    # views (groups: velocity RMSE 0.14 -> 0.24 m/s, position NEES 7.3), so these keep a margin.
    meas_std: float = 0.015  # m
    meas_std_per_m: float = 0.002  # m per m of range
    init_pos_std: float = 0.0  # m, added to the measurement std of the birth cluster
    init_vel_std: float = 0.6  # m/s, a newborn track's velocity prior (pedestrians walk 0.3-1.2 m/s)
    # The measured centre of a body is off its true centre along the line of sight by an offset that persists
    # over many scans: the circle fit's fixed radius (ClusterConfig.fit_radius) against the body's own. On
    # the scripted scenes the radial centre error has a std of 0.028 m, of which 0.025 m persists (its
    # autocovariance at 0.1-2 s lag is 85 % of its variance, correlation -0.9 with radius - fit_radius),
    # while the rest and the tangential error (0.012-0.015 m) are white. The filter cannot average such an
    # offset away, so its covariance describes the error from the sensed centre; the reported position
    # covariance adds the offset's variance along the bearing ("consider" covariance of an unestimated bias,
    # Bar-Shalom, Li and Kirubarajan 2001, sec. 8.4; Schmidt 1966). The gate does not: the offset is common
    # to the prediction and the measurement and cancels in the innovation. 0.015 of the 0.025 m measured:
    # meas_std keeps a margin that holds some of it already. Position NEES in [1.48, 2.59] (the 95 % band of
    # docs/tracking.md) on 12 of the 15 scene and condition rows (10 before); 0.02 put most rows near 1.4,
    # 0.012 near 2.2 with groups at 4.0. 0: off.
    centre_bias_std: float = 0.015  # m

    def validate(self) -> None:
        check_range("kalman.accel_std", self.accel_std, 0.0, 100.0, lo_open=True)
        if self.manoeuvre_accel_std != 0.0:
            check_range("kalman.manoeuvre_accel_std", self.manoeuvre_accel_std, self.accel_std, 100.0)
        # Open ends keep both models' predicted probabilities positive (the IMM divides by them).
        check_range("kalman.manoeuvre_enter", self.manoeuvre_enter, 0.0, 1.0, lo_open=True, hi_open=True)
        check_range("kalman.manoeuvre_leave", self.manoeuvre_leave, 0.0, 1.0, lo_open=True, hi_open=True)
        check_range("kalman.turn_rate", self.turn_rate, 0.0, 720.0)
        check_range("kalman.turn_accel_std", self.turn_accel_std, 0.0, 100.0, lo_open=True)
        check_range("kalman.turn_enter", self.turn_enter, 0.0, 0.5, lo_open=True, hi_open=True)
        check_range("kalman.turn_leave", self.turn_leave, 0.0, 1.0, lo_open=True, hi_open=True)
        if self.turn_rate > 0.0:
            # The quiet model's row of the Markov chain: what it leaves for the others must be below 1.
            out = (self.manoeuvre_enter if self.manoeuvre_accel_std != 0.0 else 0.0) + 2 * self.turn_enter
            if not out < 1.0:
                raise ConfigError(
                    f"kalman.manoeuvre_enter + 2 * kalman.turn_enter = {out:g} must be below 1 (the quiet "
                    "model's switching probabilities per scan)"
                )
        check_range("kalman.meas_std", self.meas_std, 0.0, 10.0, lo_open=True)
        check_range("kalman.meas_std_per_m", self.meas_std_per_m, 0.0, 1.0)
        check_range("kalman.init_pos_std", self.init_pos_std, 0.0, 10.0)
        check_range("kalman.init_vel_std", self.init_vel_std, 0.0, 100.0, lo_open=True)
        check_range("kalman.centre_bias_std", self.centre_bias_std, 0.0, 1.0)


@dataclass
class AssociationConfig:
    """Gated assignment of clusters to tracks and the track life cycle."""

    # chi^2 quantile for 2 degrees of freedom: 13.8 is the 0.999 quantile; the gate must not reject
    # a correct cluster when the NEES is honest, and the Euclidean cap keeps a coasting track's growing
    # covariance from swallowing a distant cluster.
    gate_chi2: float = 13.8
    gate_max_dist: float = 1.0  # m
    hidden_gate_max_dist: float = 0.6  # m, the Euclidean gate of a track coasting beyond report_max_misses
    method: Literal["greedy", "hungarian"] = "greedy"  # hungarian (scipy, per env) is the reference
    # n: consecutive hits that confirm a tentative track. 2 rather than 3: the static map and the motion
    # rule already keep furniture and wall fragments out of the reported tracks; 3 cost 2-3 % recall.
    birth_hits: int = 2
    # m: consecutive misses that delete a confirmed track: 3 s of coasting at 10 Hz, so that a person hidden
    # behind another or a pillar is re-acquired under the same id. Most ID switches in the scripted crowd
    # were people hidden for 2-4 s who came back under a new id; 3 s instead of 2 s took the pooled switches
    # from 5.4 to 3.6 per 100 person-seconds, once the slots (TrackerConfig.max_tracks) were enough for the
    # hidden tracks (with 64 slots the crowd's recall fell to 0.87) and a hidden track's Euclidean gate
    # (hidden_gate_max_dist) no longer let it take a passer-by from the opposite lane. A coasting track is
    # reported only for its first ``report_max_misses`` misses: reporting 2 s of coasting lost 3 % precision
    # on the procedural worlds (a constant-velocity prediction walks through walls), so the hidden remainder
    # only keeps the id.
    max_misses: int = 30
    report_max_misses: int = 9
    birth_min_dist: float = 0.35  # m, no new track this close to an existing one (a split cluster)
    # A confirmed, moving track that no cluster falls in the gate of takes the nearest unassigned cluster
    # within this distance of its prediction (never a static-looking one), keeps its id and motion flag, and
    # restarts (position at the cluster, the newborn's covariance, and its predicted velocity with
    # ``reacquire_keep_velocity``, else velocity 0). With one constant-velocity filter a person who stopped
    # dead from 1.2 m/s left the gate within two scans, and a new track born on them never showed motion,
    # so the standing person was dropped as furniture; the IMM follows most stops, and a restart from rest
    # of a walker who only left the gate (a group's neighbours, 0.8 m) cost velocity RMSE (groups 0.16 m/s
    # at 0.8 m from rest, 0.14 at 0.5 m keeping the velocity, 0.10 with no re-acquisition). 0: off.
    reacquire_dist: float = 0.5  # m
    reacquire_keep_velocity: bool = True  # restart from the predicted velocity instead of rest
    # Stitching: a hidden track (coasting beyond report_max_misses) whose person reappears outside its gate
    # and re-acquisition reach gets a new, tentative track there. When that track is confirmed, it takes the
    # id (and the motion flag) of the nearest hidden track whose prediction lies within
    # ``hidden_gate_max_dist + stitch_growth * (time hidden)`` (at most ``stitch_max_dist``) and whose velocity
    # differs from the new track's by at most ``stitch_max_dv``; the hidden track is deleted. The new track
    # keeps its own filter (its covariance is that of a young track). The reach grows with the time hidden
    # because the prediction's error does (a walker's speed error of 0.1-0.3 m/s over 1-3 s); the velocity
    # test keeps a passer-by of the opposite lane (1-3 m/s apart) from taking a hidden walker's id, which a
    # wider gate alone did (see hidden_gate_max_dist). On the scripted scenes 40 % of the ID switches in the
    # first second after a reappearance were a hidden track 0.6-1.2 m from its person and a new track born
    # beside it (docs/tracking.md). 0: off.
    # Tuned on the scripted scenes: 0.2 m/s, 1.0 m and 0.6 m/s took the switches in the first second after a
    # reappearance from 10.4 to 7.6 per 100 person-seconds (pooled 3.6 -> 2.9, recall unchanged); a wider
    # reach (0.5 m/s, 1.5-2 m) or velocity test (1.0 m/s) stitched crowd neighbours (pooled 3.5-4.1).
    stitch_growth: float = 0.2  # m per s hidden
    stitch_max_dist: float = 1.0  # m
    stitch_max_dv: float = 0.6  # m/s
    # Static round furniture and box corners are pedestrian-sized and pedestrian-shaped: only motion, or
    # the static map's memory of persistent returns, tells them apart. With ``require_motion`` a confirmed
    # track is reported (``valid``) once it has shown motion, and before that ("unproven") only while its
    # cluster is not static-looking (StaticMapConfig), it is younger than ``motion_grace`` and it is not
    # coasting. Motion is latched once the filtered position has moved ``moving_dist`` from the birth point,
    # or the speed exceeds ``moving_speed`` with ``moving_chi2`` significance against the velocity
    # covariance, on a cluster that is not static-looking. Without the static map a grace of 1 s gave
    # recall 0.89 / precision 0.88, no grace 0.78 / 0.95: waiting for motion costs recall, trusting shape
    # costs precision; the map gives both (docs/tracking.md).
    require_motion: bool = True
    motion_grace: float = 3.0  # s, bounds how long an object the map never proves static is reported
    # An unproven track (no motion latched) is reported only while its misses are at most this: a track
    # that has never moved and lost its cluster is most likely a wall fragment that has vanished.
    unproven_max_misses: int = 0
    moving_dist: float = 0.30  # m
    moving_speed: float = 0.20  # m/s
    moving_chi2: float = 13.8

    def validate(self) -> None:
        check_range("association.gate_chi2", self.gate_chi2, 0.0, 1e6, lo_open=True)
        check_range("association.gate_max_dist", self.gate_max_dist, 0.0, 100.0, lo_open=True)
        check_range("association.hidden_gate_max_dist", self.hidden_gate_max_dist, 0.0, 100.0, lo_open=True)
        if self.method not in ("greedy", "hungarian"):
            raise ConfigError(f"association.method={self.method!r} must be one of greedy, hungarian")
        if self.method == "hungarian" and importlib.util.find_spec("scipy") is None:
            raise ConfigError(
                "association.method='hungarian' needs scipy, which is not installed: pip install 'dugmr[hungarian]'"
            )
        if not 1 <= self.birth_hits <= 1000:
            raise ConfigError(f"association.birth_hits={self.birth_hits} is outside the allowed range [1, 1000]")
        if not 1 <= self.max_misses <= 10000:
            raise ConfigError(f"association.max_misses={self.max_misses} is outside the allowed range [1, 10000]")
        if not 0 <= self.report_max_misses <= 10000:
            raise ConfigError(
                f"association.report_max_misses={self.report_max_misses} is outside the allowed range [0, 10000]"
            )
        check_range("association.reacquire_dist", self.reacquire_dist, 0.0, 100.0)
        if not isinstance(self.reacquire_keep_velocity, bool):
            raise ConfigError(
                f"association.reacquire_keep_velocity={self.reacquire_keep_velocity!r} must be true or false"
            )
        check_range("association.birth_min_dist", self.birth_min_dist, 0.0, 10.0)
        check_range("association.stitch_growth", self.stitch_growth, 0.0, 100.0)
        check_range("association.stitch_max_dist", self.stitch_max_dist, 0.0, 100.0)
        check_range("association.stitch_max_dv", self.stitch_max_dv, 0.0, 100.0)
        check_range("association.motion_grace", self.motion_grace, 0.0, 1e6)
        if not 0 <= self.unproven_max_misses <= 10000:
            raise ConfigError(
                f"association.unproven_max_misses={self.unproven_max_misses} is outside the allowed range [0, 10000]"
            )
        check_range("association.moving_dist", self.moving_dist, 0.0, 100.0)
        check_range("association.moving_speed", self.moving_speed, 0.0, 100.0)
        check_range("association.moving_chi2", self.moving_chi2, 0.0, 1e6)


@dataclass
class StaticMapConfig:
    """Memory of where returns have persisted, to tell static objects from pedestrians at first sight.

    A periodic grid in the odometry frame (``size`` x ``size`` cells of ``resolution``; a point maps to
    cell ``floor(x / resolution) mod size``, so no map bounds are needed). Per cell: the tick of the first
    return of its current run (a run ends when no return falls in the cell for more than ``gap`` seconds),
    of its last return, and of its last return while proven static. A cell is proven static when its run
    has lasted ``persist`` seconds (a walking pedestrian's surface leaves a cell within
    ``resolution / speed``, 0.2-0.7 s; furniture never does), and stays flagged while it keeps receiving
    returns no more than ``keep`` seconds apart, so furniture that reappears after an occlusion is
    recognised at once. A cluster is static-looking when at least ``fraction`` of its returns fall in
    flagged cells; such a cluster neither latches a track's motion flag nor lets an unproven track be
    reported.
    """

    enabled: bool = True
    # 0.2 m x 64 cells: a 12.8 m period in 48 KB per environment. The map is the largest state, and its
    # cache misses are a large part of the tracker's cost at B=64: 128 cells (192 KB each) measured the
    # same recall and precision, 0.25 m cells cost 1 % recall (a slow pedestrian stays longer in a cell).
    # Two returns alias only when 12.8 m apart along x or y, both within the 8 m range: on opposite sides.
    resolution: float = 0.2  # m
    size: int = 64  # cells per side, a power of two
    gap: float = 0.5  # s, dropouts and noise may skip a few scans without ending a run
    persist: float = 1.0  # s
    keep: float = 5.0  # s
    fraction: float = 0.5

    def validate(self) -> None:
        check_range("static_map.resolution", self.resolution, 0.0, 10.0, lo_open=True)
        if self.size < 8 or self.size > 4096 or self.size & (self.size - 1):
            raise ConfigError(f"static_map.size={self.size} must be a power of two in [8, 4096]")
        check_range("static_map.gap", self.gap, 0.0, 1e6)
        check_range("static_map.persist", self.persist, 0.0, 1e6)
        check_range("static_map.keep", self.keep, 0.0, 1e6)
        check_range("static_map.fraction", self.fraction, 0.0, 1.0)


@dataclass
class TrackerConfig:
    """Everything :class:`dugmr.perception.transform.Tracker` needs."""

    # M, track slots per environment (tentative and confirmed share them). 16 tracks and 24 clusters lost
    # most of a crowd (the scripted crowd, 20-60 in view: recall 0.37); 64 and 64 held those in view, but
    # not them and the hidden tracks that keep their ids for 3 s as well (crowd recall 0.87); 96 did (128
    # scored the same). When the slots are full, a birth takes the longest-hidden track's slot. Free slots
    # cost the numba kernel little: it loops over the live tracks.
    max_tracks: int = 96
    max_clusters: int = 64  # kept clusters per scan passed to association (nearest first beyond that)
    num_beams: int = 360  # expected scan length (the simulator's lidar.num_beams)
    range_max: float = 8.0  # m, returns beyond this are invalid (the simulator's lidar.range_max)
    dt: float = 0.1  # s, prediction step; must equal the env's dt (checked when attached to an env)
    # "auto" = numba on CPU when installed; "torch" = the pure-torch reference (any device).
    backend: Literal["auto", "torch", "numba"] = "auto"
    # Optional: track each environment's scan on a second core while the simulator ray-casts the next ones
    # (dugmr.perception.overlap): the same results, bit for bit. Off by default: it pays only where a second
    # core is idle (7-8 % of env-only throughput on the development VM, less than nothing on a busy one);
    # `python -m dugmr.speed.tracker_overhead 64` tells whether it pays here. Used only where it can
    # be (numba backend, serial kernels, 2 CPUs and 2 numba threads, the tracker reading the simulator's scan).
    overlap: bool = False
    clustering: ClusterConfig = field(default_factory=ClusterConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    static_map: StaticMapConfig = field(default_factory=StaticMapConfig)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if not 1 <= self.max_tracks <= 1024:
            raise ConfigError(f"max_tracks={self.max_tracks} is outside the allowed range [1, 1024]")
        if not 1 <= self.max_clusters <= 4096:
            raise ConfigError(f"max_clusters={self.max_clusters} is outside the allowed range [1, 4096]")
        if not 8 <= self.num_beams <= 4096:
            raise ConfigError(f"num_beams={self.num_beams} is outside the allowed range [8, 4096]")
        check_range("range_max", self.range_max, 0.0, 100.0, lo_open=True)
        check_range("dt", self.dt, 0.0, 1.0, lo_open=True)
        if self.backend not in ("auto", "torch", "numba"):
            raise ConfigError(f"backend={self.backend!r} must be one of auto, torch, numba")
        if not isinstance(self.overlap, bool):
            raise ConfigError(f"overlap={self.overlap!r} must be true or false")
        self.clustering.validate()
        self.kalman.validate()
        self.association.validate()
        self.static_map.validate()
        widest = (self.clustering.max_gap_beams + 1) * 2 * math.pi / self.num_beams
        if math.radians(self.clustering.lambda_deg) <= widest:
            raise ConfigError(
                "clustering.lambda_deg must exceed the angle spanned by max_gap_beams + 1 beams "
                f"({math.degrees((self.clustering.max_gap_beams + 1) * 2 * math.pi / self.num_beams):.2f} deg)"
            )


def tracker_config(data: TrackerConfig | Mapping[str, Any] | None = None, **overrides: Any) -> TrackerConfig:
    """A validated :class:`TrackerConfig` from a config, a mapping (e.g. a Hydra node) or ``None``."""
    if isinstance(data, TrackerConfig):
        if not overrides:
            return data
        data = dataclasses.asdict(data)
    return from_dict(TrackerConfig, {**dict(data or {}), **overrides})
