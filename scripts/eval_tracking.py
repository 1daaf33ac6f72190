"""Tracking quality against simulator ground truth; writes the results section of ``docs/tracking.md``.

    python scripts/eval_tracking.py                       # 3 motion modes x 16 envs x 600 steps, seed 0
    python scripts/eval_tracking.py --num-envs 8 --steps 300 --no-docs --json runs/tracking.json

Runs :func:`dugmr.benchmark.tracking.evaluate_all` over the procedural training worlds with scripted
(planner pursuit), random and rotate-in-place robot motion, scoring two trackers on the same rollouts: the
default (batched greedy association, numba) and the Hungarian reference (scipy, per environment). Prints
one Markdown table per tracker and checks the floors of the tracking issue: recall >= 0.90, precision >=
0.90, velocity RMSE <= 0.15 m/s on tracks older than 1 s, mean position NEES in [1, 4]. The results
section of ``docs/tracking.md`` (between the ``<!-- results -->`` markers) is rewritten with the tables,
the command, the seed, the machine and the date; the rest of that file is hand-written.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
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


def table(rows: dict[str, dict[str, float]]) -> str:
    """Markdown: one row per (tracker or mode), one column per metric; a failed floor is marked."""
    head = "| | " + " | ".join(c[1] for c in COLUMNS) + " |"
    sep = "| --- | " + " | ".join("---:" for _ in COLUMNS) + " |"
    lines = [head, sep]
    for name, s in rows.items():
        cells = []
        for key, _, fmt, floor in COLUMNS:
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
    p.add_argument("--json", type=str, default=None, help="also write the numbers here")
    p.add_argument("--no-docs", action="store_true", help="print only; leave docs/tracking.md alone")
    args = p.parse_args()

    import torch

    from dugmr.benchmark.tracking import MODES, evaluate_all

    torch.set_num_threads(1)
    result = evaluate_all(MODES, num_envs=args.num_envs, steps=args.steps, seed=args.seed, configs=TRACKERS)
    pooled = result["pooled"]
    per_mode = {f"{r['mode']}": r["trackers"]["greedy (default)"] for r in result["runs"]}
    wall = sum(r["wall_s"] for r in result["runs"])
    cmd = "python scripts/eval_tracking.py " + " ".join(sys.argv[1:])
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    machine = (
        f"{platform.machine()}, {os.cpu_count()} CPU cores, "
        f"Python {platform.python_version()}, torch {torch.__version__}"
    )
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
        ]
    )
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        slim = {
            "pooled": pooled,
            "per_mode": per_mode,
            "command": cmd,
            "machine": machine,
            "date": when,
            "floors_met": ok,
        }
        Path(args.json).write_text(json.dumps(slim, indent=2))
    if not args.no_docs:
        doc = DOC.read_text()
        if BEGIN not in doc or END not in doc:
            raise SystemExit(f"{DOC} lacks the results markers {BEGIN!r} ... {END!r}")
        head, rest = doc.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        DOC.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")
        print(f"\nwrote the results section of {DOC}")


if __name__ == "__main__":
    main()
