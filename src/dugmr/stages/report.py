"""``dugmr stage=report``: Table I (SR / CR / TR / mean successful speed) from evaluation runs, as Markdown.

Collects ``summary.json`` of every run directory matched by ``stage.runs`` (globs; a glob may also match
``summary.json`` files), keeps those of ``stage.benchmark`` (all when null) and writes ``stage.output``:
the paper's Table I rows (its Isaac Sim benchmark) each followed by our runs of the same method
(``stage.paper_rows`` maps our method names to the paper's), then our methods the paper has no row for,
then our results per crowd density. Paper rows and ours are labelled in a Source column.
"""

from __future__ import annotations

import glob
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from dugmr.benchmark.paper import PAPER_TABLE_I

PAPER_SOURCE = "paper (Isaac Sim, 90 ep.)"


def collect(patterns: Sequence[str], benchmark: str | None = None) -> list[tuple[Path, dict[str, Any]]]:
    """(path, summary) of every summary.json the globs reach, sorted by method then path."""
    found: dict[Path, dict[str, Any]] = {}
    for pat in patterns:
        for m in sorted(glob.glob(str(pat))):
            p = Path(m)
            f = p / "summary.json" if p.is_dir() else p
            if f.name != "summary.json" or not f.is_file():
                continue
            s = json.loads(f.read_text())
            if benchmark is not None and s.get("benchmark") != benchmark:
                continue
            found[f.resolve()] = s
    return sorted(found.items(), key=lambda kv: (str(kv[1].get("method")), str(kv[0])))


def pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * float(x):.1f}%"


def speed(x: float | None) -> str:
    return "–" if x is None else f"{float(x):.3f}"


def _ours(s: Mapping[str, Any]) -> str:
    return f"ours ({s.get('benchmark')}, {s.get('episodes')} ep.)"


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def render(summaries: Sequence[tuple[Path, Mapping[str, Any]]], paper_rows: Mapping[str, str], title: str = "") -> str:
    """The Markdown report: Table I with paper and our rows, then our per-density table, then sources."""
    to_paper = {str(k): str(v) for k, v in paper_rows.items()}
    header = ["Group", "Method", "Source", "SR ↑", "CR ↓", "TR ↓", "v̄ (m/s) ↑"]
    lines = [
        f"# {title or 'Table I: simulation results'}",
        "",
        "Rows labelled *paper* are the DUGM-R paper's Table I (its held-out Isaac Sim clinical-logistics",
        "benchmark, 90 episodes); rows labelled *ours* are runs of `dugmr stage=evaluate` in this project's 2-D",
        "simulator on the benchmark named in the Source column (docs/benchmark.md). The benchmarks differ: compare",
        "orderings and trends, not absolute numbers. SR / CR / TR are over all episodes; v̄ is the mean executed",
        "linear velocity over successful episodes. Regenerate with `dugmr stage=report`.",
        "",
        _row(header),
        _row(["---"] * 3 + ["---:"] * 4),
    ]
    used: set[int] = set()
    last_group = None
    for pr in PAPER_TABLE_I:
        group = pr.group if pr.group != last_group else ""
        last_group = pr.group
        lines.append(
            _row([group, pr.method, PAPER_SOURCE, f"{pr.sr:.1f}%", f"{pr.cr:.1f}%", f"{pr.tr:.1f}%", f"{pr.speed:.3f}"])
        )
        for i, (_, s) in enumerate(summaries):
            if to_paper.get(str(s.get("method"))) == pr.method:
                used.add(i)
                lines.append(
                    _row(
                        [
                            "",
                            f"{s.get('method')}",
                            _ours(s),
                            pct(s.get("success_rate")),
                            pct(s.get("collision_rate")),
                            pct(s.get("timeout_rate")),
                            speed(s.get("mean_success_speed")),
                        ]
                    )
                )
    rest = [(i, s) for i, (_, s) in enumerate(summaries) if i not in used]
    for j, (_, s) in enumerate(rest):
        lines.append(
            _row(
                [
                    "Ours only" if j == 0 else "",
                    str(s.get("method")),
                    _ours(s),
                    pct(s.get("success_rate")),
                    pct(s.get("collision_rate")),
                    pct(s.get("timeout_rate")),
                    speed(s.get("mean_success_speed")),
                ]
            )
        )
    if summaries:
        lines += [
            "",
            "## Ours per crowd density",
            "",
            _row(["Method", "Benchmark", "Density", "Episodes", "SR", "CR", "TR", "v̄ (m/s)"]),
            _row(["---"] * 3 + ["---:"] * 5),
        ]
        for _, s in summaries:
            for d, r in (s.get("per_density") or {}).items():
                lines.append(
                    _row(
                        [
                            str(s.get("method")),
                            str(s.get("benchmark")),
                            str(d),
                            str(r.get("episodes")),
                            pct(r.get("success_rate")),
                            pct(r.get("collision_rate")),
                            pct(r.get("timeout_rate")),
                            speed(r.get("mean_success_speed")),
                        ]
                    )
                )
        lines += ["", "## Sources", ""]
        for p, s in summaries:
            lines.append(f"- {s.get('method')} ({s.get('benchmark')}): `{_rel(p)}`")
    else:
        lines += ["", "No evaluation runs found yet: run `dugmr stage=evaluate controller=<name>` first."]
    return "\n".join(lines) + "\n"


def _rel(p: Path) -> str:
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(p)


def run(cfg: DictConfig) -> dict[str, Any]:
    st = cfg.stage
    runs = st.runs
    patterns = [str(runs)] if isinstance(runs, str) else [str(r) for r in runs]
    bench = st.get("benchmark")
    summaries = collect(patterns, None if bench is None else str(bench))
    paper_rows = OmegaConf.to_container(st.paper_rows, resolve=True) if st.get("paper_rows") is not None else {}
    text = render(summaries, paper_rows)  # type: ignore[arg-type]
    out = Path(str(st.output))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"report: {len(summaries)} run(s) -> {out}", flush=True)
    return {"output": str(out), "runs": [str(p) for p, _ in summaries]}
