"""Calibrate the clinical benchmark's pedestrian condition on the classical baselines only (issue: benchmark
pedestrians like the paper's). No learned controller takes part.

    python scripts/calibrate_benchmark_pedestrians.py                       # every point, DWA / MPPI / ORCA
    python scripts/calibrate_benchmark_pedestrians.py --tasks-per-density 10 --seeds 0 --controllers orca dwa
    python scripts/calibrate_benchmark_pedestrians.py --report-only         # tabulate what has run
    python scripts/calibrate_benchmark_pedestrians.py --report-only --docs  # ... into docs/ (explicit)

Each point of :data:`POINTS` is a ``benchmark.pedestrians`` override (the behaviour-mode mix and how animated
pedestrians perceive the robot; docs/benchmark.md, "Pedestrian condition"). For every (point, controller,
seed) the script runs ``dugmr stage=evaluate controller=<c> benchmark=clinical benchmark.seeds=[<seed>]
<point's overrides>`` into ``<out>/<point>/<c>_seed<seed>``, ``--jobs`` at a time, and skips a run whose
``summary.json`` already records the same controller, seed, tasks and pedestrian condition (so the sweep
resumes after an interruption, also on another machine once its run directories are copied). The objective
of a point is the paper's: the summed absolute SR, CR and TR differences (percentage points) between our
DWA, Nav2 MPPI and ORCA and the paper's Table I (``dugmr.benchmark.paper``), pooled over the seeds. The
table (``calibration.md``, ``calibration.json``) and the figure (each baseline's SR and CR per point, the
paper's as dashed lines) go to ``<out>`` and, with ``--docs``, to docs/ and docs/figures/.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from dugmr.benchmark.paper import PAPER_TABLE_I

REPO = Path(__file__).resolve().parents[1]
PAPER_NAME = {"dwa": "DWA", "mppi": "Nav2 MPPI", "orca": "ORCA"}
CONTROLLERS = ["mppi", "dwa", "orca"]  # slowest first


def _animated(
    strength: float,
    fov: float,
    delay: float,
    rng: float = 0.3,
    view: float = 4.0,
    stop: float = 0.0,
    cone: float = 0.0,
    still: float = 0.0,
) -> dict[str, Any]:
    an: dict[str, Any] = {"robot_strength": strength, "robot_range": rng, "fov": fov, "view_range": view,
                          "reaction_delay": delay}  # fmt: skip
    if stop > 0:  # stops for a robot on its way within ``stop`` m (AnimatedConfig.stop_distance, 60 deg cone)
        an["stop_distance"] = stop
    if cone > 0:  # ... within this full angle about its walking direction (AnimatedConfig.stop_angle)
        an["stop_angle"] = cone
    if still > 0:  # the robot is noticed only while it moves no faster (AnimatedConfig.notice_below_speed)
        an["notice_below_speed"] = still
    return {"modes": {"reactive": 0.0, "animated": 1.0, "unaware": 0.0}, "animated": an}


# The swept conditions, from pedestrians that ignore the robot to pedestrians that always give way, in order of
# how strongly the crowd avoids the robot. "a<A>_f<fov>_d<delay>": every pedestrian animated.
POINTS: dict[str, dict[str, Any]] = {
    "unaware": {"modes": {"reactive": 0.0, "animated": 0.0, "unaware": 1.0}},
    "a0.5_f120_d0.5": _animated(0.5, 120.0, 0.5),
    "a1_f120_d0.5": _animated(1.0, 120.0, 0.5),
    "a2_f120_d0.5": _animated(2.0, 120.0, 0.5),
    "a2_f180_d0.2": _animated(2.0, 180.0, 0.2),
    "a4_f180_d0.2": _animated(4.0, 180.0, 0.2),
    "a2_f180_d0.2_r0.45": _animated(2.0, 180.0, 0.2, rng=0.45),
    "a4_f180_d0.2_r0.45": _animated(4.0, 180.0, 0.2, rng=0.45),
    "a4_f90_d0.2_r0.6": _animated(4.0, 90.0, 0.2, rng=0.6),  # strong, but blind to a robot beside them
    "a4_f120_d0.5_r0.6": _animated(4.0, 120.0, 0.5, rng=0.6),  # strong, but late
    "a2_f180_d0.2_r0.45_s0.8": _animated(2.0, 180.0, 0.2, rng=0.45, stop=0.8),  # ... and stop for it ahead
    "a2_f180_d0.2_r0.45_s1.2": _animated(2.0, 180.0, 0.2, rng=0.45, stop=1.2),
    "a4_f90_d0.2_r0.6_s0.8": _animated(4.0, 90.0, 0.2, rng=0.6, stop=0.8),
    "a4_f180_d0_r0.6": _animated(4.0, 180.0, 0.0, rng=0.6),
    # Screen 3: walkers that halt for a robot on their way (a waiting DWA or MPPI is not walked into) but
    # avoid it weakly or late otherwise (an ORCA robot that counts on them to share the avoidance is hit).
    "a2_f180_d0.2_s1.2": _animated(2.0, 180.0, 0.2, stop=1.2),
    "a0.5_f120_d0.5_s1.2": _animated(0.5, 120.0, 0.5, stop=1.2),
    "a2_f180_d0.2_r0.45_s1.2_c120": _animated(2.0, 180.0, 0.2, rng=0.45, stop=1.2, cone=120.0),
    "a0.5_f120_d0.5_s1.2_c120": _animated(0.5, 120.0, 0.5, stop=1.2, cone=120.0),
    "a0.5_f120_d0.5_s0.8_c120": _animated(0.5, 120.0, 0.5, stop=0.8, cone=120.0),
    # Screen 4: a robot is noticed only while it (nearly) stands still ("_v<speed>", m/s): the waiting DWA and
    # MPPI are routed around and waited for, a moving ORCA robot is not anticipated.
    "a2_f180_d0.2_s1.2_v0.05": _animated(2.0, 180.0, 0.2, stop=1.2, still=0.05),
    "a4_f180_d0.2_r0.45_s1.2_c120_v0.05": _animated(4.0, 180.0, 0.2, rng=0.45, stop=1.2, cone=120.0, still=0.05),
    "a4_f180_d0.2_r0.45_s1.2_c120_v0.1": _animated(4.0, 180.0, 0.2, rng=0.45, stop=1.2, cone=120.0, still=0.1),
    "a4_f180_d0_r0.6_v0.05": _animated(4.0, 180.0, 0.0, rng=0.6, still=0.05),
    # Screen 5: no sideways avoidance of the robot at all, only the 120-degree stop rule (a walker halts for
    # a robot in its way, and otherwise walks its route): ORCA, which expects the others to share the
    # avoidance, meets walkers that do not; the waiting DWA and MPPI are waited for.
    "a0_f120_d0.5_s1.2_c120": _animated(0.0, 120.0, 0.5, stop=1.2, cone=120.0),
    "a0_f180_d0.2_s1.2_c120": _animated(0.0, 180.0, 0.2, stop=1.2, cone=120.0),
    "a0_f120_d0.5_s0.8_c120": _animated(0.0, 120.0, 0.5, stop=0.8, cone=120.0),
    # Screen 6 (after the 90-task confirmation: DWA times out half as often as the paper's): wider and deeper
    # stop rules around the best point, so that more walkers halt for a robot that waits for them (deadlocks).
    "a2_f180_d0.2_r0.45_s1.5_c150": _animated(2.0, 180.0, 0.2, rng=0.45, stop=1.5, cone=150.0),
    "a2_f180_d0.2_r0.45_s1.2_c180": _animated(2.0, 180.0, 0.2, rng=0.45, stop=1.2, cone=180.0),
    "a2_f180_d0.2_r0.45_s2.0_c120": _animated(2.0, 180.0, 0.2, rng=0.45, stop=2.0, cone=120.0),
    "mix_reactive25_unaware75": {"modes": {"reactive": 0.25, "animated": 0.0, "unaware": 0.75}},
    "mix_reactive50_unaware50": {"modes": {"reactive": 0.5, "animated": 0.0, "unaware": 0.5}},
    "reactive": {"modes": {"reactive": 1.0, "animated": 0.0, "unaware": 0.0}},
}


def hydra_value(node: Any) -> str:
    """A nested mapping in Hydra's override grammar: ``{modes:{reactive:0.0,...},...}``."""
    if isinstance(node, dict):
        return "{" + ",".join(f"{k}:{hydra_value(v)}" for k, v in node.items()) + "}"
    return repr(node)


def parse_sets(items: list[str]) -> dict[str, Any]:
    """``--set controller.<field>=<value>`` items -> {field: value} (value parsed as YAML: 0.22, true, ...)."""
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.startswith("controller.") or key.count(".") != 1:
            raise SystemExit(f"--set {item!r}: expected controller.<field>=<value> (controller.footprint_radius=0.22)")
        out[key.split(".", 1)[1]] = yaml.safe_load(value)
    return out


def run_matches(
    run_dir: Path,
    controller: str,
    seed: int,
    point: dict[str, Any],
    tasks_per_density: int | None,
    sets: dict[str, Any] | None = None,
) -> bool:
    """Whether ``run_dir`` holds a finished run of exactly this request (not merely a run with this name);
    ``sets``: controller fields the run must record (``--set``)."""
    f = run_dir / "summary.json"
    if not f.is_file():
        return False
    s = json.loads(f.read_text())
    cfg = s.get("config", {})
    bm = cfg.get("benchmark", {})
    peds = bm.get("pedestrians") or {}
    wanted = json.loads(json.dumps(point))

    def sub(a: Any, b: Any) -> bool:  # every key of the request has the recorded value
        if isinstance(a, dict):
            return isinstance(b, dict) and all(sub(v, b.get(k)) for k, v in a.items())
        return a == b or (isinstance(a, (int, float)) and isinstance(b, (int, float)) and float(a) == float(b))

    return (
        s.get("controller") == controller
        and s.get("eval_seeds") == [seed]
        and bm.get("tasks_per_density") == tasks_per_density
        and sub(wanted, peds)
        and sub(sets or {}, cfg.get("controller", {}))
    )


def run_sweep(args: argparse.Namespace) -> None:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    threads = args.threads or max(1, cores // args.jobs)
    sets = parse_sets(args.set)
    queue = []
    for c in args.controllers:  # slowest first, then by point
        for name in args.points:
            for seed in args.seeds:
                run_dir = Path(args.out) / name / f"{c}_seed{seed}"
                if run_matches(run_dir, c, seed, POINTS[name], args.tasks_per_density, sets):
                    continue
                tpd = "null" if args.tasks_per_density is None else str(args.tasks_per_density)
                cmd = [
                    sys.executable, "-m", "dugmr.cli", "stage=evaluate", f"controller={c}", "benchmark=clinical",
                    f"benchmark.seeds=[{seed}]", f"benchmark.tasks_per_density={tpd}", f"run_dir={run_dir}",
                    f"stage.num_threads={threads}", "stage.progress=false", "stage.save_trajectories=false",
                    f"hydra.run.dir={run_dir}/hydra", f"benchmark.pedestrians={hydra_value(POINTS[name])}",
                    *(f"++{item}" for item in args.set),  # ++: also fields the controller node leaves unset
                ]  # fmt: skip
                queue.append((f"{name}/{c}_seed{seed}", run_dir, cmd))
    print(f"calibration: {len(queue)} run(s) to do, {args.jobs} at a time, {threads} thread(s) each", flush=True)
    running: list[tuple[str, subprocess.Popen, float]] = []
    failed: list[str] = []
    t0 = time.time()
    while queue or running:
        while queue and len(running) < args.jobs:
            label, run_dir, cmd = queue.pop(0)
            run_dir.mkdir(parents=True, exist_ok=True)
            log = open(run_dir / "evaluate.log", "w")  # noqa: SIM115 - closed when the process ends
            print(f"[{time.time() - t0:7.0f} s] start {label}", flush=True)
            running.append((label, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), time.time()))
        time.sleep(2.0)
        for item in list(running):
            label, proc, start = item
            if proc.poll() is None:
                continue
            running.remove(item)
            if proc.returncode != 0:
                failed.append(label)
            status = "done" if proc.returncode == 0 else f"FAILED (exit {proc.returncode})"
            print(f"[{time.time() - t0:7.0f} s] {status} {label} in {time.time() - start:.0f} s", flush=True)
    if failed:
        raise SystemExit(f"failed: {failed} (see their evaluate.log)")


def collect(out: Path, points: list[str], controllers: list[str]) -> list[dict[str, Any]]:
    """Per point: each controller's SR / CR / TR pooled over the seeds that ran, and the objective."""
    paper = {r.method: r for r in PAPER_TABLE_I}
    rows = []
    for name in points:
        row: dict[str, Any] = {"point": name, "condition": POINTS[name], "controllers": {}}
        total, complete = 0.0, True
        for c in controllers:
            n = {"success": 0, "collision": 0, "timeout": 0}
            hit = {"pedestrian": 0, "static": 0}  # what the collisions hit (runs that record it)
            seeds, machines = [], set()
            for f in sorted((out / name).glob(f"{c}_seed*/summary.json")):
                s = json.loads(f.read_text())
                for k in n:
                    n[k] += int(s[k])
                eps_file = f.with_name("episodes.jsonl")
                if eps_file.is_file():
                    for line in eps_file.read_text().splitlines():
                        kind = json.loads(line).get("collided_with") if line.strip() else None
                        if kind in hit:
                            hit[kind] += 1
                seeds += s.get("eval_seeds", [])
                machines.add(str((s.get("machine") or {}).get("cpu_model", "?")))
            eps = sum(n.values())
            if not eps:
                complete = False
                continue
            sr, cr, tr = (100.0 * n[k] / eps for k in ("success", "collision", "timeout"))
            p = paper[PAPER_NAME[c]]
            diff = abs(sr - p.sr) + abs(cr - p.cr) + abs(tr - p.tr)
            total += diff
            row["controllers"][c] = {
                "episodes": eps, "seeds": sorted(seeds), "sr": sr, "cr": cr, "tr": tr, "abs_diff": diff,
                "machines": sorted(machines), "collisions_with": hit,
            }  # fmt: skip
        row["objective"] = total if complete else None
        rows.append(row)
    return rows


def render(rows: list[dict[str, Any]], controllers: list[str], command: str) -> str:
    paper = {r.method: r for r in PAPER_TABLE_I}
    head = " | ".join(f"{PAPER_NAME[c]} SR / CR / TR" for c in controllers)
    lines = [
        "| point | " + head + " | objective (pts) |",
        "| --- | " + " | ".join("---" for _ in controllers) + " | --- |",
        "| paper Table I | "
        + " | ".join(f"{paper[PAPER_NAME[c]].sr:.1f} / {paper[PAPER_NAME[c]].cr:.1f} / {paper[PAPER_NAME[c]].tr:.1f}"
                     for c in controllers)
        + " | 0 |",
    ]  # fmt: skip
    for r in rows:
        cells = []
        for c in controllers:
            x = r["controllers"].get(c)
            cells.append("–" if x is None else f"{x['sr']:.1f} / {x['cr']:.1f} / {x['tr']:.1f} (n={x['episodes']})")
        obj = "incomplete" if r["objective"] is None else f"{r['objective']:.1f}"
        lines.append(f"| {r['point']} | " + " | ".join(cells) + f" | {obj} |")
    done = [r for r in rows if r["objective"] is not None]
    best = min(done, key=lambda r: r["objective"])["point"] if done else None
    machines = sorted({m for r in rows for x in r["controllers"].values() for m in x["machines"]})
    return (
        "\n".join(lines)
        + f"\n\nBest point (lowest objective among complete rows): **{best}**. Command: `{command}`. "
        + f"CPU: {', '.join(machines) or '?'}. Date: {time.strftime('%Y-%m-%d')}.\n"
    )


def plot(rows: list[dict[str, Any]], controllers: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paper = {r.method: r for r in PAPER_TABLE_I}
    # one row per rate, points along x (categories: markers, no lines between them)
    fig, axes = plt.subplots(2, 1, figsize=(max(11.0, 0.42 * len(rows)), 8), sharex=True)
    x = list(range(len(rows)))
    for ax, key, title in ((axes[0], "sr", "success rate %"), (axes[1], "cr", "collision rate %")):
        for j, c in enumerate(controllers):
            ys = [r["controllers"].get(c, {}).get(key) for r in rows]
            color = f"C{j}"
            ax.plot([i + 0.12 * (j - 1) for i, y in zip(x, ys, strict=True) if y is not None],
                    [y for y in ys if y is not None], "o", color=color, label=PAPER_NAME[c])  # fmt: skip
            ax.axhline(getattr(paper[PAPER_NAME[c]], key), color=color, ls="--", lw=1)
        ax.set_title(title + " (dashed: paper)")
        ax.set_ylim(-5, 100)
        ax.grid(alpha=0.3)
    axes[1].set_xticks(x, [r["point"] for r in rows], rotation=55, ha="right", fontsize=8)
    axes[0].legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--points", nargs="+", default=list(POINTS), choices=list(POINTS))
    p.add_argument("--controllers", nargs="+", default=CONTROLLERS, choices=CONTROLLERS)
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--tasks-per-density", type=int, default=None, help="the first n tasks of each density")
    p.add_argument("--threads", type=int, default=None, help="torch threads per run (default: cores / jobs)")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", default="runs/calibration")
    p.add_argument("--report-only", action="store_true", help="tabulate the runs that exist, run nothing")
    p.add_argument("--set", nargs="*", default=[], help="controller.<field>=<value> for every run (a sensitivity "
                   "run, e.g. controller.footprint_radius=0.22; use its own --out)")  # fmt: skip
    p.add_argument("--docs", action="store_true", help="also write docs/calibration.md and the figure")
    args = p.parse_args()
    if args.jobs < 1:
        raise SystemExit(f"--jobs={args.jobs}: must be >= 1")
    if not args.report_only:
        run_sweep(args)
    out = Path(args.out)
    rows = collect(out, args.points, args.controllers)
    command = "python scripts/calibrate_benchmark_pedestrians.py " + " ".join(sys.argv[1:])
    text = render(rows, args.controllers, command)
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibration.md").write_text(text)
    (out / "calibration.json").write_text(json.dumps(rows, indent=1))
    plot(rows, args.controllers, out / "calibration.png")
    if args.docs:
        (REPO / "docs" / "calibration_table.md").write_text(text)
        plot(rows, args.controllers, REPO / "docs" / "figures" / "calibration.png")
    print(text)


if __name__ == "__main__":
    main()
