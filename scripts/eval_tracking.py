"""Tracking quality against simulator ground truth; writes runs/tracking.{md,json} (docs only when asked).

    python scripts/eval_tracking.py                       # 3 motion modes x 16 envs x 600 steps + scenes, seed 0
    python scripts/eval_tracking.py --num-envs 8 --steps 300 --json runs/tracking.json
    python scripts/eval_tracking.py --docs                # also rewrite the results section of docs/tracking.md
    python scripts/eval_tracking.py --no-worlds           # only the scripted situations (a minute or two)

Runs :func:`dugmr.benchmark.tracking.evaluate_all` over the procedural training worlds with scripted
(planner pursuit), random and rotate-in-place robot motion, scoring two trackers on the same rollouts: the
default (batched greedy association, numba) and the Hungarian reference (scipy, per environment). Prints
one Markdown table per tracker and checks the floors of the tracking issue: recall >= 0.90, precision >=
0.90, velocity RMSE <= 0.15 m/s on tracks older than 1 s, mean position NEES in [1, 4]. The results
section of ``docs/tracking.md`` (between the ``<!-- results -->`` markers) is rewritten with the tables,
the command, the seed, the machine and the date; the rest of that file is hand-written.

Then the scripted situations (:mod:`dugmr.benchmark.tracking_scenes`: stops, groups, crowds, occlusion,
sharp turns), one row per scene and one per condition (standing, close neighbour, crowded, reappearing,
turning, few beams, far), with the floors of the real-walking issue: pooled recall >= 0.92, recall >= 0.85
in each scene row, pooled velocity RMSE <= 0.12 m/s, ID switches <= 4 per 100 person-seconds.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "tracking.md"
BEGIN, END = "<!-- results: begin (scripts/eval_tracking.py) -->", "<!-- results: end -->"

# (metric, label, format, floor check or None)
COLUMNS: list[tuple[str, str, str, Any]] = [
    ("recall", "recall", "{:.3f}", lambda v: v >= 0.90),
    ("precision", "precision", "{:.3f}", lambda v: v >= 0.90),
    ("precision_visible", "precision (visible only)", "{:.3f}", None),
    ("pos_rmse", "pos RMSE m", "{:.3f}", None),
    ("vel_rmse_age_gt_1s", "vel RMSE m/s (age > 1 s)", "{:.3f}", lambda v: v <= 0.15),
    ("nees_pos_mean", "pos NEES mean (2 dof)", "{:.2f}", lambda v: 1.0 <= v <= 4.0),
    ("nees_pos_in_95", "pos NEES in 95 % bound", "{:.3f}", None),
    ("nees_vel_mean_age_gt_1s", "vel NEES mean (age > 1 s)", "{:.2f}", None),
    ("id_switches_per_100_ped_s", "ID switches / 100 ped-s", "{:.2f}", None),
    ("pedestrian_seconds_visible", "visible ped-s", "{:.0f}", None),
]
TRACKERS = {"greedy (default)": None, "hungarian (reference)": {"association": {"method": "hungarian"}}}
SCENE_COLUMNS: list[tuple[str, str, str, Any]] = [
    ("recall", "recall", "{:.3f}", None),
    ("precision", "precision", "{:.3f}", None),
    ("pos_rmse", "pos RMSE m", "{:.3f}", None),
    ("vel_rmse_age_gt_1s", "vel RMSE m/s (age > 1 s)", "{:.3f}", None),
    ("nees_pos_mean", "pos NEES mean (2 dof)", "{:.2f}", None),
    ("nees_vel_mean_age_gt_1s", "vel NEES mean (age > 1 s)", "{:.2f}", None),
    ("id_switches_per_100_ped_s", "ID switches / 100 ped-s", "{:.2f}", None),
    ("pedestrian_seconds_visible", "visible ped-s", "{:.0f}", None),
]


def scene_floors(r: dict[str, Any]) -> list[str]:
    """The real-walking issue's floors that the scripted situations miss (empty: all met)."""
    p = r["pooled"]
    miss = []
    if not p["recall"] >= 0.92:
        miss.append(f"pooled recall {p['recall']:.3f} < 0.92")
    miss += [f"{k} recall {v['recall']:.3f} < 0.85" for k, v in r["scenes"].items() if not v["recall"] >= 0.85]
    if not p["vel_rmse_age_gt_1s"] <= 0.12:
        miss.append(f"velocity RMSE {p['vel_rmse_age_gt_1s']:.3f} > 0.12 m/s")
    if not p["id_switches_per_100_ped_s"] <= 4:
        miss.append(f"ID switches {p['id_switches_per_100_ped_s']:.2f} > 4 per 100 ped-s")
    return miss


def machine_line() -> str:
    import torch

    model = platform.processor() or platform.machine()
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    return (
        f"{model} ({platform.machine()}), {os.cpu_count()} CPU cores, Python {platform.python_version()}, "
        f"torch {torch.__version__}"
    )


def table(rows: dict[str, dict[str, float]], columns: list[tuple[str, str, str, Any]] = COLUMNS) -> str:
    """Markdown: one row per (tracker or mode), one column per metric; a failed floor is marked."""
    head = "| | " + " | ".join(c[1] for c in columns) + " |"
    sep = "| --- | " + " | ".join("---:" for _ in columns) + " |"
    lines = [head, sep]
    for name, s in rows.items():
        cells = []
        for key, _, fmt, floor in columns:
            v = s[key]
            cell = fmt.format(v)
            if floor is not None and not floor(v):
                cell += " (below floor)"
            cells.append(cell)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def floors_met(summary: dict[str, float]) -> bool:
    return all(floor(summary[key]) for key, _, _, floor in COLUMNS if floor is not None)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=600, help="batched steps per motion mode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scene-envs", type=int, default=8, help="environments per scripted scene")
    p.add_argument("--scene-steps", type=int, default=200, help="steps per scripted scene (10 Hz)")
    p.add_argument("--json", type=str, default="runs/tracking.json", help="where the numbers go")
    p.add_argument("--out", type=str, default="runs/tracking.md", help="where the Markdown goes")
    p.add_argument("--docs", action="store_true", help="also rewrite the results section of docs/tracking.md")
    p.add_argument("--no-worlds", action="store_true", help="only the scripted situations")
    args = p.parse_args()

    import torch

    from dugmr.benchmark.tracking import MODES, evaluate_all
    from dugmr.benchmark.tracking_scenes import evaluate_scenes

    torch.set_num_threads(1)
    scenes = evaluate_scenes(num_envs=args.scene_envs, steps=args.scene_steps, seed=args.seed)["default"]
    miss = scene_floors(scenes)
    scene_text = "\n\n".join(
        [
            f"**Scripted situations** (`dugmr.benchmark.tracking_scenes`; {args.scene_envs} environments x "
            f"{args.scene_steps} steps per scene, seed {args.seed}, default tracker), one row per scene:",
            table({**scenes["scenes"], "pooled": scenes["pooled"]}, SCENE_COLUMNS),
            "Pooled over all scenes by the pedestrian's state at the step (the real-walking check's breakdown):",
            table(scenes["conditions"], SCENE_COLUMNS),
            "Floors (pooled recall >= 0.92, recall >= 0.85 per scene, velocity RMSE <= 0.12 m/s, ID switches <= "
            f"4 / 100 ped-s): **{'met' if not miss else 'NOT met: ' + '; '.join(miss)}**.",
        ]
    )
    if args.no_worlds:
        print(scene_text)
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"scenes": scenes, "machine": machine_line()}, indent=2))
        return
    result = evaluate_all(MODES, num_envs=args.num_envs, steps=args.steps, seed=args.seed, configs=TRACKERS)
    pooled = result["pooled"]
    per_mode = {f"{r['mode']}": r["trackers"]["greedy (default)"] for r in result["runs"]}
    wall = sum(r["wall_s"] for r in result["runs"])
    cmd = "python scripts/eval_tracking.py " + " ".join(sys.argv[1:])
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    machine = machine_line()
    ok = floors_met(pooled["greedy (default)"])
    text = "\n\n".join(
        [
            f"Command: `{cmd.strip()}` (seed {args.seed}; {args.num_envs} environments x {args.steps} steps per "
            f"motion mode, modes {', '.join(MODES)}; default env and tracker configs). Machine: {machine}. "
            f"Date: {when}. Wall time {wall:.0f} s.",
            "**Pooled over the three motion modes**, both trackers on the same rollouts:",
            table(pooled),
            "**Default tracker per motion mode:**",
            table(per_mode),
            f"Floors (recall >= 0.90, precision >= 0.90, velocity RMSE <= 0.15 m/s for tracks older than 1 s, "
            f"mean position NEES in [1, 4]) on the pooled default tracker: **{'met' if ok else 'NOT met'}**.",
            scene_text,
        ]
    )
    print(text)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    slim = {
        "pooled": pooled,
        "per_mode": per_mode,
        "scenes": scenes,
        "command": cmd,
        "machine": machine,
        "date": when,
        "floors_met": ok,
        "scene_floors_missed": miss,
    }
    Path(args.json).write_text(json.dumps(slim, indent=2))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text + "\n")
    if args.docs:
        doc = DOC.read_text()
        if BEGIN not in doc or END not in doc:
            raise SystemExit(f"{DOC} lacks the results markers {BEGIN!r} ... {END!r}")
        head, rest = doc.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        DOC.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")
        print(f"\nwrote the results section of {DOC}")


if __name__ == "__main__":
    main()
