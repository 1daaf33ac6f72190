"""``dugmr stage=replay stage.bag=<path>``: a controller on a recorded ROS 2 bag (``deploy/replay.py``).

    dugmr stage=replay stage.bag=runs/record/.../bag_0                       # DUGM-R, torch networks
    dugmr stage=replay stage.bag=... stage.backend=onnx stage.bundle=<dir>   # the exported bundle
    dugmr stage=replay stage.bag=... controller=dwa                          # any controller
    dugmr stage=replay stage.bag=robot_log stage.goal=[2.0,0.5] stage.scan_rate=hold   # a 5 Hz robot log

Writes ``run_dir/replay_bag/`` (/cmd_vel, /dugmr/risk, /dugmr/mode), ``run_dir/replay.png`` and
``run_dir/replay.json`` (steps, modes, stops by reason, log events, scan timing, and the largest difference
to the bag's own /cmd_vel).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from dugmr.deploy.planner import LocalPlanner
from dugmr.deploy.replay import ReplayConfig, replay, write_summary


def make_planner(cfg: DictConfig) -> LocalPlanner:
    st, node = cfg.stage, cfg.get("controller")
    kw: dict[str, Any] = {"scan_timeout": float(st.scan_timeout), "nan_beams": str(st.nan_beams)}
    if node is not None and node.get("_target_") and node.get("name") != "dugm_r":
        return LocalPlanner.from_node(cfg, node, **kw)
    backend = str(st.backend)
    if backend == "onnx":
        if not st.get("bundle"):
            raise ValueError("stage.backend=onnx needs stage.bundle=<dir of dugmr stage=export>")
        return LocalPlanner.from_bundle(str(st.bundle), **kw)
    return LocalPlanner.from_run(str(st.run), backend=backend, **kw)


def run(cfg: DictConfig) -> dict[str, Any]:
    st = cfg.stage
    if not st.get("bag"):
        raise ValueError("stage=replay needs stage.bag=<a ROS 2 bag directory> (sqlite3 or mcap)")
    run_dir = Path(str(cfg.run_dir))
    run_dir.mkdir(parents=True, exist_ok=True)
    planner = make_planner(cfg)
    goal = None if st.get("goal") is None else (float(st.goal[0]), float(st.goal[1]))
    rcfg = ReplayConfig(
        scan_topic=str(st.scan_topic),
        odom_topic=str(st.odom_topic),
        goal_topic=str(st.goal_topic) if st.get("goal_topic") else None,
        goal=goal,
        reference_topic=str(st.reference_topic),
        scan_rate=str(st.scan_rate),
        scan_timeout=float(st.scan_timeout),
        odom_timeout=float(st.odom_timeout),
        odom_jump=float(st.odom_jump),
    )
    out_bag = run_dir / str(st.out_bag)
    if out_bag.exists():
        raise FileExistsError(f"{out_bag} exists: choose another run_dir or stage.out_bag")
    summary = replay(str(st.bag), planner, rcfg, out_bag, str(st.storage), run_dir / str(st.figure))
    write_summary(summary, run_dir / "replay.json")
    dv, dw = summary["max_abs_dv"], summary["max_abs_dw"]
    cmp = "" if dv is None else f"; vs the bag's /cmd_vel: max |dv| {dv:.2g} m/s, max |dw| {dw:.2g} rad/s"
    print(
        f"replay: {summary['steps']} steps, modes {summary['modes']}, stops {summary['stops']}{cmp} -> {run_dir}",
        flush=True,
    )
    return summary
