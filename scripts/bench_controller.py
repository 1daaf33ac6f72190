"""Per-step compute time of each classical controller (the controller call only, not the env step).

For every controller and batch size B (default 1 and 16) the controller drives ``make_env(B, tracks=True)``
for ``--warmup`` + ``--steps`` steps; each call is timed with the wall clock (mean and p95) and with the
process CPU clock (mean: robust when other jobs share the CPU). Prints a Markdown table.

    OMP_NUM_THREADS=1 python scripts/bench_controller.py
    OMP_NUM_THREADS=1 python scripts/bench_controller.py --batch 1 16 --steps 30 --json bench.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]


@torch.no_grad()
def bench(name: str, batch: int, steps: int, warmup: int, seed: int, overrides: dict) -> dict:
    from dugmr import make_env
    from dugmr.control import make_controller

    env = make_env(batch, seed=seed, tracks=True)
    node = yaml.safe_load((ROOT / "conf" / "controller" / f"{name}.yaml").read_text())
    node.update(overrides)
    ctrl = make_controller(node, env)
    td = env.reset()
    ctrl.reset()
    wall, cpu = [], []
    for i in range(warmup + steps):
        t0, c0 = time.perf_counter(), time.process_time()
        td = ctrl(td)
        t1, c1 = time.perf_counter(), time.process_time()
        if i >= warmup:
            wall.append(1000 * (t1 - t0))
            cpu.append(1000 * (c1 - c0))
        td = env.step_mdp(env.step(td))
        done = td.get("done", None)
        if done is not None and bool(done.any()):
            ctrl.reset(done.reshape(-1))
    w = np.asarray(wall)
    return {
        "controller": name,
        "batch": batch,
        "steps": steps,
        "overrides": overrides,
        "wall_mean_ms": float(w.mean()),
        "wall_p95_ms": float(np.percentile(w, 95)),
        "cpu_mean_ms": float(np.mean(cpu)),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controllers", nargs="+", default=["stop", "dwa", "mppi", "orca"])
    p.add_argument("--batch", nargs="+", type=int, default=[1, 16])
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--seed", type=int, default=10007)
    p.add_argument("--set", nargs="*", default=[], help="controller.field=value, e.g. mppi.batch_size=500")
    p.add_argument("--json", type=Path, default=None, help="also write the rows to this JSON file")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    overrides: dict[str, dict] = {}
    for item in args.set:
        key, _, value = item.partition("=")
        name, _, field = key.partition(".")
        overrides.setdefault(name, {})[field] = yaml.safe_load(value)
    rows = []
    for name in args.controllers:
        for b in args.batch:
            rows.append(bench(name, b, args.steps, args.warmup, args.seed, overrides.get(name, {})))
            print(f"# {name} B={b}: {rows[-1]['wall_mean_ms']:.1f} ms/step", file=sys.stderr, flush=True)
    print("| controller | B | mean ms/step | p95 ms/step | CPU ms/step |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['controller']} | {r['batch']} | {r['wall_mean_ms']:.1f} | {r['wall_p95_ms']:.1f} | "
            f"{r['cpu_mean_ms']:.1f} |"
        )
    if args.json:
        meta = {
            "python": sys.version.split()[0],
            "torch": torch.__version__,
            "machine": platform.machine(),
            "threads": torch.get_num_threads(),
        }
        args.json.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
