"""``dugmr stage=replay``: a controller on a recorded ROS 2 bag (the simulator's or a robot's), open loop.

Each control step takes the scan from the bag, the odometry at the scan's stamp (the latest message at or
before it) and the goal (a topic, or a fixed point in the odometry frame from the command line), runs
:class:`~dugmr.deploy.planner.LocalPlanner` and writes the command (``/cmd_vel``), the RVF score
(``/dugmr/risk``) and the mode (``/dugmr/mode``) to an output bag; a figure shows them against the bag's own
``/cmd_vel`` when it has one.

What real logs contain, and what is done about it:

    invalid returns     0.0 (LDS-01), +-inf, or outside [range_min, range_max] of the LaserScan -> invalid;
                        another beam layout is resampled by angle to the policy's (``bag.to_policy_scan``)
                        or refused when it cannot be (a narrower field of view, beams too coarse)
    scan rate           one control step per scan when the median scan period is within 25 % of the control
                        step (jitter is fine); otherwise refused with the rate found, unless
                        ``scan_rate="hold"``: a step every ``dt``, each using the newest scan (the tracker
                        steps once per scan, its Kalman step the median scan period), as the ROS node
                        does with a 5 Hz LDS-01
    missing messages    a scan older than ``scan_timeout`` at a step, or no odometry within
                        ``odom_timeout`` before it, gives a stop for that step; a gap between scans longer
                        than ``scan_timeout`` restarts the tracker (its constant-velocity model assumes one
                        scan per step)
    odometry resets     a jump of the odometry pose by more than ``odom_jump`` m between two messages restarts
                        the tracker (tracks live in the odometry frame); a goal in the odometry frame that
                        predates the reset is not used (stop until a newer goal)
    duplicate stamps    a scan with the stamp of the previous one is dropped (counted)
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dugmr.config import ConfigError
from dugmr.deploy.bag import BagWriter, LidarGeometry, Message, read_topics, to_policy_scan, yaw_of
from dugmr.deploy.planner import Command, LocalPlanner

SCAN_RATES = ("auto", "hold")


@dataclass
class ReplayConfig:
    scan_topic: str = "/scan"
    odom_topic: str = "/odom"
    goal_topic: str | None = None  # None: /local_goal if the bag has it, else /goal_pose
    goal: tuple[float, float] | None = None  # a fixed goal in the odometry frame (overrides goal_topic)
    reference_topic: str = "/cmd_vel"  # the bag's own commands, to compare with
    scan_rate: str = "auto"
    rate_tolerance: float = 0.25  # fraction of dt
    scan_timeout: float = 0.3
    odom_timeout: float = 0.2
    odom_jump: float = 0.5
    events: list[str] = field(default_factory=list)

    def validate(self) -> None:
        if self.scan_rate not in SCAN_RATES:
            raise ConfigError(f"stage.scan_rate={self.scan_rate!r}: choose one of {SCAN_RATES}")
        for name in ("rate_tolerance", "scan_timeout", "odom_timeout", "odom_jump"):
            if not float(getattr(self, name)) > 0:
                raise ConfigError(f"stage.{name}={getattr(self, name)}: must be > 0")


def _latest(times: list[int], t: int) -> int:
    """Index of the last time <= t (-1: none)."""
    return bisect.bisect_right(times, t) - 1


def control_steps(scan_t: list[int], dt: float, cfg: ReplayConfig) -> tuple[list[tuple[int, int, bool]], dict]:
    """The control steps (stamp ns, scan index, new scan?) of a replay and the scan timing it found."""
    if len(scan_t) < 2:
        return [(t, i, True) for i, t in enumerate(scan_t)], {"scans": len(scan_t)}
    per = np.diff(np.asarray(scan_t, dtype=np.int64)).astype(np.float64) / 1e9
    timing: dict[str, Any] = {
        "scans": len(scan_t),
        "period_median_s": float(np.median(per)),
        "period_p95_s": float(np.percentile(per, 95)),
        "period_max_s": float(per.max()),
        "rate_hz": float(1.0 / np.median(per)),
    }
    if abs(timing["period_median_s"] - dt) <= cfg.rate_tolerance * dt:
        timing["mode"] = "one step per scan"
        return [(t, i, True) for i, t in enumerate(scan_t)], timing
    if cfg.scan_rate != "hold":
        raise ConfigError(
            f"scans arrive every {timing['period_median_s']:.3f} s (median, {timing['rate_hz']:.1f} Hz) but the "
            f"policy runs at a control step of {dt:.3f} s: the tracker's constant-velocity model and the policy "
            "expect one scan per step. Record at the control rate, or set stage.scan_rate=hold to step every dt "
            "on the newest scan (as the ROS node does)"
        )
    timing["mode"] = "hold: a step every dt on the newest scan, the tracker stepped by the scan period"
    dt_ns = int(round(dt * 1e9))
    steps, last = [], -1
    for t in range(scan_t[0], scan_t[-1] + 1, dt_ns):
        i = _latest(scan_t, t)
        steps.append((t, i, i != last))
        last = i
    return steps, timing


def replay(
    bag: str | Path,
    planner: LocalPlanner,
    cfg: ReplayConfig | None = None,
    out_bag: str | Path | None = None,
    storage: str = "sqlite3",
    figure: str | Path | None = None,
) -> dict[str, Any]:
    """Replay ``bag`` through ``planner``; returns a summary (and the per-step arrays under ``"series"``)."""
    cfg = cfg or ReplayConfig()
    cfg.validate()
    goal_topics = [cfg.goal_topic] if cfg.goal_topic else ["/local_goal", "/goal_pose"]
    msgs = read_topics(bag, [cfg.scan_topic, cfg.odom_topic, cfg.reference_topic, *goal_topics])
    scans: list[Message] = []
    dropped = 0
    for m in msgs[cfg.scan_topic]:
        if scans and m.t_ns == scans[-1].t_ns:
            dropped += 1
            continue
        scans.append(m)
    if not scans:
        raise ValueError(f"bag {bag} has no {cfg.scan_topic} messages (sensor_msgs/msg/LaserScan)")
    goal_topic = None
    if cfg.goal is None:
        goal_topic = next((t for t in goal_topics if msgs.get(t)), None)
        if goal_topic is None:
            raise ValueError(
                f"bag {bag} has no goal on {goal_topics}: give one with stage.goal_topic=<topic> or "
                "stage.goal=[x,y] (odometry frame)"
            )
    odoms = msgs[cfg.odom_topic]
    odom_t = [m.t_ns for m in odoms]
    goals = msgs[goal_topic] if goal_topic else []
    goal_t = [m.t_ns for m in goals]
    ref = msgs[cfg.reference_topic]
    ref_t = [m.t_ns for m in ref]
    scan_t = [m.t_ns for m in scans]
    dt = float(planner.env_cfg.dt)
    steps, timing = control_steps(scan_t, dt, cfg)
    timing["duplicate_scans_dropped"] = dropped
    policy_geom = planner.geometry
    src_geom = LidarGeometry.of_msg(scans[0].msg)
    to_policy_scan(np.asarray(scans[0].msg.ranges), src_geom, policy_geom)  # refuse a bad geometry up front
    events: list[str] = []
    series: dict[str, list[float]] = {k: [] for k in ("t", "v", "w", "risk", "recovery", "stop", "ref_v", "ref_w")}
    modes: dict[str, int] = {}
    hold = timing.get("mode", "").startswith("hold")
    planner.set_scan_period(timing["period_median_s"] if hold else None)
    planner.reset()
    planner.stops = {}
    last_odom_i, last_pose, reset_at = -1, None, -1
    prev_scan_t: int | None = None
    writer = BagWriter(out_bag, storage) if out_bag is not None else None
    t_start = steps[0][0]
    try:
        if writer is not None:
            writer.__enter__()
        for t, si, new in steps:
            scan = scans[si]
            cmd: Command | None = None
            if new and prev_scan_t is not None and (scan.t_ns - prev_scan_t) / 1e9 > cfg.scan_timeout:
                gap = (scan.t_ns - prev_scan_t) / 1e9
                events.append(f"{(t - t_start) / 1e9:.2f} s: scan gap of {gap:.2f} s, tracker restarted")
                planner.reset_perception()
            if new:
                prev_scan_t = scan.t_ns
            oi = _latest(odom_t, t)
            if (t - scan.t_ns) / 1e9 > cfg.scan_timeout:
                cmd = planner.stop(f"scan stale: {(t - scan.t_ns) / 1e9:.2f} s old")
            elif oi < 0 or (t - odom_t[oi]) / 1e9 > cfg.odom_timeout:
                cmd = planner.stop("odometry missing")
            if cmd is None:
                om = odoms[oi].msg
                pose = (om.pose.pose.position.x, om.pose.pose.position.y, yaw_of(om.pose.pose.orientation))
                twist = (om.twist.twist.linear.x, om.twist.twist.angular.z)
                if oi != last_odom_i:
                    for j in range(last_odom_i + 1, oi + 1):
                        p = odoms[j].msg.pose.pose.position
                        if last_pose is not None and math.hypot(p.x - last_pose[0], p.y - last_pose[1]) > cfg.odom_jump:
                            events.append(
                                f"{(odom_t[j] - t_start) / 1e9:.2f} s: odometry jumped "
                                f"{math.hypot(p.x - last_pose[0], p.y - last_pose[1]):.2f} m (reset), tracker restarted"
                            )
                            planner.reset_perception()
                            reset_at = odom_t[j]
                        last_pose = (p.x, p.y)
                    last_odom_i = oi
                goal, frame = None, "odom"
                if cfg.goal is not None:
                    goal = (float(cfg.goal[0]), float(cfg.goal[1]))
                else:
                    gi = _latest(goal_t, t)
                    if gi >= 0:
                        g = goals[gi].msg
                        frame = "odom" if g.header.frame_id in ("odom", "map", "") else "base"
                        if frame == "odom" and goals[gi].t_ns < reset_at:
                            goal = None
                        else:
                            goal = (g.pose.position.x, g.pose.position.y)
                if goal is None:
                    cmd = planner.stop("no goal (none yet, or it predates an odometry reset)")
                else:
                    ranges = to_policy_scan(np.asarray(scan.msg.ranges), LidarGeometry.of_msg(scan.msg), policy_geom)
                    cmd = planner.step(ranges, scan.t_ns / 1e9, pose, twist, goal, frame, new_scan=new)
            modes[cmd.mode] = modes.get(cmd.mode, 0) + 1
            ri = _latest(ref_t, t)
            ok_ref = ri >= 0 and ref_t[ri] == t
            series["t"].append((t - t_start) / 1e9)
            series["v"].append(cmd.v)
            series["w"].append(cmd.w)
            series["risk"].append(cmd.risk)
            series["recovery"].append(float(cmd.mode == "recovery"))
            series["stop"].append(float(cmd.mode == "stop"))
            series["ref_v"].append(ref[ri].msg.linear.x if ok_ref else float("nan"))
            series["ref_w"].append(ref[ri].msg.angular.z if ok_ref else float("nan"))
            if writer is not None:
                writer.twist(t, cmd.v, cmd.w, "/cmd_vel")
                writer.float32(t, cmd.risk, "/dugmr/risk")
                writer.string(t, cmd.label, "/dugmr/mode")
    finally:
        if writer is not None:
            writer.__exit__(None, None, None)
    arr = {k: np.asarray(v, dtype=np.float64) for k, v in series.items()}
    has_ref = np.isfinite(arr["ref_v"])
    summary: dict[str, Any] = {
        "bag": str(bag),
        "steps": len(steps),
        "modes": modes,
        "stops": dict(planner.stops),
        "events": events,
        "timing": timing,
        "goal": list(cfg.goal) if cfg.goal is not None else goal_topic,
        "scan_geometry": src_geom.__dict__,
        "resampled": not src_geom.same_beams(policy_geom),
        "compared_steps": int(has_ref.sum()),
        "max_abs_dv": float(np.abs(arr["v"] - arr["ref_v"])[has_ref].max()) if has_ref.any() else None,
        "max_abs_dw": float(np.abs(arr["w"] - arr["ref_w"])[has_ref].max()) if has_ref.any() else None,
        "out_bag": None if out_bag is None else str(out_bag),
    }
    if figure is not None:
        summary["figure"] = str(plot_replay(arr, figure, planner))
    summary["series"] = series
    return summary


def plot_replay(arr: dict[str, np.ndarray], path: str | Path, planner: LocalPlanner) -> Path:
    """v, w (replay and the bag's own commands) and the RVF score with the switch thresholds over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = arr["t"]
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for a, key, unit in ((ax[0], "v", "v [m/s]"), (ax[1], "w", "w [rad/s]")):
        if np.isfinite(arr[f"ref_{key}"]).any():
            a.plot(t, arr[f"ref_{key}"], color="0.6", lw=3, label="bag /cmd_vel")
        a.plot(t, arr[key], color="C0", lw=1, label="replay")
        a.set_ylabel(unit)
        a.legend(loc="upper right", fontsize=8)
    ax[2].plot(t, arr["risk"], color="C3", lw=1, label="RVF score")
    ctrl = planner.controller
    for name in ("eps_on", "eps_return"):
        if hasattr(ctrl, name):
            ax[2].axhline(getattr(ctrl, name), ls="--", lw=0.8, color="k")
    for key, color in (("recovery", "C1"), ("stop", "C7")):
        on = arr[key] > 0
        if on.any():
            ax[2].fill_between(t, 0, 1, where=on, color=color, alpha=0.25, step="mid", label=key)
    ax[2].set_ylim(0, 1)
    ax[2].set_ylabel("risk")
    ax[2].set_xlabel("t [s]")
    ax[2].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_summary(summary: dict[str, Any], path: str | Path) -> Path:
    """The summary without the per-step series, as JSON."""
    path = Path(path)
    path.write_text(json.dumps({k: v for k, v in summary.items() if k != "series"}, indent=2) + "\n")
    return path
