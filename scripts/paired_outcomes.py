"""Paired comparison of two evaluation runs on the same tasks: outcome changes and an exact McNemar test.

    python scripts/paired_outcomes.py runs/evaluate/dugm_clinical runs/evaluate/dugm_r_clinical

Reads each run's ``episodes.jsonl`` (``dugmr stage=evaluate``), pairs episodes by task, and prints how many
collisions became successes and the reverse, the other changes, the unchanged counts, and the two-sided
exact McNemar p-value on the collision <-> success pairs (the binomial test of the discordant pairs).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def outcomes(run: Path) -> dict[int, str]:
    path = run / "episodes.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path} not found: give the run_dir of a `dugmr stage=evaluate` run")
    return {int(e["task"]): str(e["outcome"]) for e in map(json.loads, path.read_text().splitlines())}


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for ``b`` and ``c`` discordant pairs."""
    n = b + c
    if n == 0:
        return 1.0
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2**n)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("before", type=Path, help="run_dir of the reference method")
    p.add_argument("after", type=Path, help="run_dir of the compared method")
    args = p.parse_args()
    a, b = outcomes(args.before), outcomes(args.after)
    if set(a) != set(b):
        raise SystemExit(f"the runs cover different tasks ({len(a)} and {len(b)}; {len(set(a) ^ set(b))} differ)")
    changes: dict[tuple[str, str], int] = {}
    for t in sorted(a):
        changes[(a[t], b[t])] = changes.get((a[t], b[t]), 0) + 1
    saved, lost = changes.get(("collision", "success"), 0), changes.get(("success", "collision"), 0)
    print(f"{len(a)} tasks: {args.before.name} -> {args.after.name}")
    for (x, y), n in sorted(changes.items()):
        print(f"  {x:>9} -> {y:<9} {n}")
    p_value = mcnemar_exact(saved, lost)
    print(f"collision -> success {saved}, success -> collision {lost}: exact McNemar p = {p_value:.3f}")


if __name__ == "__main__":
    main()
