"""End-to-end training throughput of the nominal stage (collection plus PPO updates) and where time goes.

    python scripts/bench_train.py                                 # DUGM, default config, 8 updates
    python scripts/bench_train.py --updates 12 --json runs/bench_train.json observation=ogm stage.num_threads=1
    python scripts/bench_train.py --from-metrics runs/nominal_dugm_paper   # the split of a finished/live run
    python scripts/bench_train.py --updates 4 --contended stage.num_threads=auto  # quiet vs one core taken

Runs ``stage=nominal`` through its ordinary ``run(cfg)`` in a temporary run directory (no validation, no
intermediate checkpoints), drops the first ``--warmup`` updates (JIT and allocator warm-up), and prints the
mean seconds per update of each part: simulator, tracker, observation, policy inference, collector overhead,
PPO update (GAE + epochs), and the env-steps per second of collection plus updates.

``--contended`` measures twice, as given and then with one busy-spinning process pinned to CPU 0 (another job
on the machine), and prints the ratio against the floor: contended >= 40 % of quiet (issue 23).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

import dugmr  # noqa: F401 - before torch: it sets OMP_WAIT_POLICY / KMP_BLOCKTIME for torch's OpenMP pool

ROOT = Path(__file__).resolve().parents[1]
FLOOR = 0.40  # contended / quiet throughput the thread choice must keep (issue 23)
SPIN = "import os; os.sched_setaffinity(0, {0})\nwhile True: pass"
PARTS = ("sim", "tracker", "observation", "transforms", "inference", "collector_other", "update")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--updates", type=int, default=8, help="PPO updates to run (default 8)")
    p.add_argument("--warmup", type=int, default=2, help="updates left out of the averages (default 2)")
    p.add_argument("--json", type=str, default=None, help="also write the result here")
    p.add_argument("--from-metrics", type=str, default=None, help="summarise an existing run directory instead")
    p.add_argument("--contended", action="store_true", help="also measure with one core taken (a spinner on CPU 0)")
    p.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. observation=ogm stage.num_threads=1")
    args = p.parse_args()
    os.environ.setdefault("WANDB_MODE", "disabled")
    if args.from_metrics:
        summarise_run(Path(args.from_metrics), args.warmup, args.json)
        return

    if not args.contended:
        measure(args)
        return
    quiet = measure(args)
    spinner = subprocess.Popen([sys.executable, "-c", SPIN])  # one core taken by another process
    try:
        time.sleep(1.0)
        busy = measure(args)
    finally:
        spinner.kill()
        spinner.wait()
    ratio = busy["env_steps_per_s"] / quiet["env_steps_per_s"]
    verdict = "ok" if ratio >= FLOOR else "BELOW FLOOR"
    print(
        f"\nquiet {quiet['env_steps_per_s']:.0f} env-steps/s ({quiet['threads_used']} threads), contended "
        f"{busy['env_steps_per_s']:.0f} ({busy['threads_used']} threads): {ratio:.0%} of quiet, floor {FLOOR:.0%}: "
        f"{verdict}"
    )
    if args.json:
        Path(args.json).write_text(json.dumps({"quiet": quiet, "contended": busy, "ratio": ratio}, indent=2))
    sys.stdout.flush()


def measure(args: argparse.Namespace) -> dict:
    """One measurement: run the nominal stage for ``--updates`` updates and print the split."""
    import torch

    from dugmr.stages.nominal_ppo import run

    with tempfile.TemporaryDirectory() as tmp:
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose(
                config_name="config",
                overrides=[
                    "stage=nominal",
                    f"run_dir={tmp}",
                    "stage.eval.every=1000000",
                    "stage.eval.final=false",
                    "stage.checkpoint.every=1000000",
                    "stage.log.curve_every=1000000",
                    "stage.progress=false",
                    *args.overrides,
                ],
            )
        cfg.stage.total_frames = int(cfg.stage.frames_per_batch) * args.updates
        t0 = time.perf_counter()
        run(cfg)
        wall = time.perf_counter() - t0
        rows = [json.loads(line) for line in (Path(tmp) / "metrics.jsonl").read_text().splitlines()]
    rows = rows[args.warmup :] or rows
    mean = {k: sum(r.get(f"time/{k}", 0.0) for r in rows) / len(rows) for k in PARTS}
    per_update = sum(mean.values())
    frames = int(cfg.stage.frames_per_batch)
    result = {
        "observation": str(cfg.observation.name),
        "num_envs": int(cfg.stage.num_envs),
        "frames_per_batch": frames,
        "num_threads": str(cfg.stage.num_threads),
        "threads_used": torch.get_num_threads(),  # what auto chose (last decision)
        "updates_measured": len(rows),
        "seconds_per_update": mean,
        "env_steps_per_s": frames / per_update,
        "collection_env_steps_per_s": frames / (per_update - mean["update"]),
        "wall_s_including_setup": wall,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "load_average": os.getloadavg(),
    }
    print(
        f"\nnominal training throughput: {result['observation']}, {result['num_envs']} envs, "
        f"{frames} frames per update, num_threads={result['num_threads']} ({result['threads_used']} used), "
        f"mean of {len(rows)} updates"
    )
    print(f"{'part':<18}{'s/update':>10}{'share':>8}")
    for k in PARTS:
        print(f"{k:<18}{mean[k]:>10.3f}{mean[k] / per_update:>8.1%}")
    print(f"{'total':<18}{per_update:>10.3f}")
    print(
        f"end to end: {result['env_steps_per_s']:.0f} env-steps/s (collection alone "
        f"{result['collection_env_steps_per_s']:.0f}); load average {result['load_average'][0]:.2f}"
    )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
    sys.stdout.flush()
    return result


def summarise_run(run_dir: Path, warmup: int, out: str | None) -> None:
    """Median time split per update of an existing run (rows with a validation are left out)."""
    import statistics

    import yaml

    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()][warmup:]
    rows = [r for r in rows if "eval/SR" not in r]
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    frames = int(cfg["stage"]["frames_per_batch"])
    med = {k: statistics.median(r.get(f"time/{k}", 0.0) for r in rows) for k in PARTS}
    fps = [r["time/fps"] for r in rows]
    result = {
        "run_dir": str(run_dir),
        "observation": cfg["observation"]["name"],
        "frames_per_batch": frames,
        "updates_measured": len(rows),
        "median_seconds_per_update": med,
        "median_env_steps_per_s": statistics.median(fps),
        "p10_p90_env_steps_per_s": [statistics.quantiles(fps, n=10)[0], statistics.quantiles(fps, n=10)[-1]],
    }
    total = sum(med.values())
    print(f"{run_dir}: {len(rows)} updates of {frames} frames ({result['observation']}), medians")
    for k in PARTS:
        print(f"{k:<18}{med[k]:>10.3f}{med[k] / total:>8.1%}")
    print(f"end to end: median {result['median_env_steps_per_s']:.0f} env-steps/s "
          f"(p10 {result['p10_p90_env_steps_per_s'][0]:.0f}, p90 {result['p10_p90_env_steps_per_s'][1]:.0f})")
    if out:
        Path(out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
