"""Evaluate several controllers on one benchmark, a few at a time: the runs behind docs/results.md.

    python scripts/run_evaluations.py --benchmark clinical --jobs 2
    python scripts/run_evaluations.py --benchmark procedural --controllers policy dugm_r orca -- stage.progress=false

Each controller runs ``dugmr stage=evaluate controller=<c> benchmark=<b> run_dir=<out>/<c>_<b>`` (with the
benchmark's default evaluation seeds unless an override after ``--`` says otherwise) as its own process,
``--jobs`` at a time in the order given (put the slowest first), each with ``stage.num_threads`` = cores /
jobs so that the processes do not fight over cores. Logs go to ``<run_dir>/evaluate.log``; the script exits
non-zero if any run failed, and then ``dugmr stage=report stage.runs='[<out>/*_<b>]' benchmark=<b>``
tabulates them.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

DEFAULT = ["mppi", "dugm_r", "policy", "dugm_stop", "orca", "dwa", "stop"]  # slowest first


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--benchmark", default="clinical")
    p.add_argument("--controllers", nargs="+", default=DEFAULT)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", default="runs/evaluate")
    p.add_argument(
        "--split-seeds",
        type=int,
        nargs="+",
        metavar="SEED",
        help="one process per (controller, seed) with benchmark.seeds=[SEED] and run_dir <c>_<b>_seed<SEED>, "
        "so that a slow controller's seeds run side by side (stage=report pools them into one row)",
    )
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides (after --)")
    args = p.parse_args()
    if args.jobs < 1:
        raise SystemExit(f"--jobs={args.jobs}: must be >= 1")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    threads = max(1, cores // args.jobs)
    # (controller, run-dir suffix, extra overrides), in the order given
    queue: list[tuple[str, str, list[str]]] = (
        [(c, f"_seed{k}", [f"benchmark.seeds=[{k}]"]) for c in args.controllers for k in args.split_seeds]
        if args.split_seeds
        else [(c, "", []) for c in args.controllers]
    )
    running: list[tuple[str, subprocess.Popen, float]] = []
    failed: list[str] = []
    t0 = time.time()
    while queue or running:
        while queue and len(running) < args.jobs:
            c, suffix, extra = queue.pop(0)
            run_dir = Path(args.out) / f"{c}_{args.benchmark}{suffix}"
            run_dir.mkdir(parents=True, exist_ok=True)
            cmd = [
                sys.executable, "-m", "dugmr.cli", "stage=evaluate", f"controller={c}",
                f"benchmark={args.benchmark}", f"run_dir={run_dir}", f"stage.num_threads={threads}",
                f"hydra.run.dir={run_dir}/hydra", *extra, *args.overrides,
            ]  # fmt: skip
            log = open(run_dir / "evaluate.log", "w")  # noqa: SIM115 - closed when the process ends
            print(f"[{time.time() - t0:7.0f} s] start {c}: {' '.join(cmd[2:])}", flush=True)
            running.append((c + suffix, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), time.time()))
        time.sleep(2.0)
        for item in list(running):
            c, proc, start = item
            if proc.poll() is None:
                continue
            running.remove(item)
            status = "done" if proc.returncode == 0 else f"FAILED (exit {proc.returncode})"
            if proc.returncode != 0:
                failed.append(c)
            print(f"[{time.time() - t0:7.0f} s] {status} {c} in {time.time() - start:.0f} s", flush=True)
    if failed:
        raise SystemExit(f"failed: {failed} (see their evaluate.log)")


if __name__ == "__main__":
    main()
