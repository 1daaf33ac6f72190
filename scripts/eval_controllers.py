"""SR / CR / TR and mean successful speed of the classical controllers on the procedural validation set.

The task set is the one the nominal stage validates on (``conf/stage/nominal.yaml`` eval): the first episode of
each of ``--envs`` environments of ``make_env(envs, seed=validation_seed, tracks=True)`` with the env defaults
(``max_steps`` 600). Environments that finish keep stepping with their outcome frozen (their controller state
is reset) until all are done or ``--max-steps`` steps have passed; an episode still running then is a timeout.

    OMP_NUM_THREADS=1 python scripts/eval_controllers.py                      # dwa, mppi, orca, stop
    OMP_NUM_THREADS=1 python scripts/eval_controllers.py --controllers mppi --envs 16 --set mppi.batch_size=500
    python scripts/eval_controllers.py --json results.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]


def load_node(name: str, overrides: dict[str, Any]) -> dict[str, Any]:
    node = yaml.safe_load((ROOT / "conf" / "controller" / f"{name}.yaml").read_text())
    node.update(overrides)
    return node


@torch.no_grad()
def evaluate(name: str, envs: int, seed: int, max_steps: int, overrides: dict[str, Any]) -> dict[str, Any]:
    from dugmr import make_env
    from dugmr.control import make_controller
    from dugmr.stages.common import first_episode_outcomes

    env = make_env(envs, seed=seed, tracks=True)
    ctrl = make_controller(load_node(name, overrides), env)
    env.set_seed(seed)
    td = env.reset()
    ctrl.reset()
    b = envs
    t0 = time.perf_counter()
    outcome, speed_sum, steps, n = first_episode_outcomes(env, td, ctrl, max_steps, on_done=ctrl.reset)
    wall = time.perf_counter() - t0
    succ = outcome == 1
    speeds = speed_sum[succ] / steps[succ].clamp(min=1)
    return {
        "controller": name,
        "envs": b,
        "seed": seed,
        "max_steps": max_steps,
        "overrides": overrides,
        "SR": float(succ.float().mean()),
        "CR": float((outcome == 2).float().mean()),
        "TR": float((outcome == 3).float().mean()),
        "speed": float(speeds.mean()) if bool(succ.any()) else float("nan"),
        "mean_episode_steps": float(steps.mean()),
        "env_steps": n,
        "wall_s": wall,
        "outcomes": outcome.tolist(),
    }


def parse_overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, _, value = item.partition("=")
        name, _, field = key.partition(".")
        if not field or not _:
            raise SystemExit(f"--set expects controller.field=value, got {item!r}")
        out.setdefault(name, {})[field] = yaml.safe_load(value)
    return out


def main(argv: list[str] | None = None) -> int:
    from dugmr.cli import root_setting  # conf/config.yaml: the one definition of the validation seed

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controllers", nargs="+", default=["dwa", "mppi", "orca", "stop"])
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--seed", type=int, default=root_setting("validation_seed"))
    p.add_argument("--max-steps", type=int, default=600)
    p.add_argument("--set", nargs="*", default=[], help="controller.field=value overrides, e.g. mppi.batch_size=500")
    p.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    overrides = parse_overrides(args.set)
    rows = []
    for name in args.controllers:
        r = evaluate(name, args.envs, args.seed, args.max_steps, overrides.get(name, {}))
        rows.append(r)
        print(
            f"{name}: SR {100 * r['SR']:.1f}%  CR {100 * r['CR']:.1f}%  TR {100 * r['TR']:.1f}%  "
            f"speed {r['speed']:.3f} m/s  ({r['envs']} envs, {r['env_steps']} steps, {r['wall_s']:.0f} s)",
            flush=True,
        )
    print()
    print("| controller | envs | SR % | CR % | TR % | speed m/s |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['controller']} | {r['envs']} | {100 * r['SR']:.1f} | {100 * r['CR']:.1f} | {100 * r['TR']:.1f} | "
            f"{r['speed']:.3f} |"
        )
    if args.json:
        meta = {"python": sys.version.split()[0], "torch": torch.__version__, "machine": platform.machine()}
        args.json.write_text(json.dumps({"meta": meta, "results": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
