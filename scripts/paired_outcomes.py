"""Paired comparison of two evaluation runs on the same tasks and seeds: outcome changes and paired tests.

    python scripts/paired_outcomes.py runs/evaluate/dugm_clinical runs/evaluate/dugm_r_clinical

Reads each run's ``episodes.jsonl`` (``dugmr stage=evaluate``), pairs episodes by (task, evaluation seed),
and prints how many collisions became successes and the reverse, the other changes, the unchanged counts,
the two-sided exact McNemar p-value on the collision <-> success pairs, and for SR and CR the paired
comparison of :func:`dugmr.benchmark.stats.paired_comparison` (difference with its task-cluster interval,
McNemar over pairs, sign-flip permutation test over tasks). ``stage=report`` prints the same tests.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from dugmr.benchmark.stats import mcnemar_exact, paired_comparison

__all__ = ["main", "mcnemar_exact", "records"]


def records(run: Path) -> list[dict[str, Any]]:
    path = run / "episodes.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path} not found: give the run_dir of a `dugmr stage=evaluate` run")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("before", type=Path, help="run_dir of the reference method")
    p.add_argument("after", type=Path, help="run_dir of the compared method")
    args = p.parse_args()
    ra, rb = records(args.before), records(args.after)

    def key(r: dict[str, Any]) -> tuple[int, Any]:
        return int(r["task"]), r.get("eval_seed")

    a, b = {key(r): str(r["outcome"]) for r in ra}, {key(r): str(r["outcome"]) for r in rb}
    if set(a) != set(b):
        raise SystemExit(
            f"the runs cover different (task, seed) pairs ({len(a)} and {len(b)}; {len(set(a) ^ set(b))} differ)"
        )
    changes: dict[tuple[str, str], int] = {}
    for t in sorted(a, key=str):
        changes[(a[t], b[t])] = changes.get((a[t], b[t]), 0) + 1
    saved, lost = changes.get(("collision", "success"), 0), changes.get(("success", "collision"), 0)
    print(f"{len(a)} (task, seed) pairs: {args.before.name} -> {args.after.name}")
    for (x, y), n in sorted(changes.items()):
        print(f"  {x:>9} -> {y:<9} {n}")
    p_value = mcnemar_exact(saved, lost)
    print(f"collision -> success {saved}, success -> collision {lost}: exact McNemar p = {p_value:.3f}")
    for outcome in ("success", "collision"):
        c = paired_comparison(ra, rb, outcome)
        iv = c["difference_ci95"]
        print(
            f"{outcome} rate {100 * c['rate_a']:.1f}% -> {100 * c['rate_b']:.1f}% "
            f"({100 * c['difference']:+.1f} pts, 95 % [{100 * iv[0]:+.1f}, {100 * iv[1]:+.1f}] "
            f"over {c['tasks']} tasks); "
            f"McNemar p = {c['mcnemar_p']}, sign-flip p over tasks = {c['sign_flip_p']:.3g}"
        )


if __name__ == "__main__":
    main()
