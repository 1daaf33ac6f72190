"""The paper's recovery case study: one task driven by the nominal policy alone and by DUGM-R, side by side.

Left: the nominal-only trajectory; right: the DUGM-R trajectory coloured by the RVF score (green low, red
high; thick where the recovery policy is in control). Pedestrian paths (ground truth, for the picture only)
in grey, fading from start to end; walls in black, furniture in grey, the goal in green.

    python scripts/plot_recovery_case.py --benchmark clinical             # checkpoints/dugm, a found task
    python scripts/plot_recovery_case.py --run runs/dugm_r --benchmark procedural --task 7

Both controllers run the benchmark's whole batch and idle finished slots, as ``stage=evaluate`` does, so the
outcomes are those of its ``episodes.jsonl``. Without ``--task`` the script picks the first task where the
nominal policy collides and DUGM-R succeeds (else the one where recovery is in control longest) and says which.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]


def rollout(run: Path, controller: str, benchmark: str, tasks: list[int], max_steps: int, seed: int) -> dict:
    """Trajectories of ``controller`` (policy | dugm_r) on ``tasks``: robot xy, RVF score, recovery flag,
    pedestrian xy per step, outcome, and the world geometry of each env slot."""
    from tensordict import TensorDict

    from dugmr.artifacts import load_policy
    from dugmr.control.base import PolicyController
    from dugmr.control.switching import SwitchingController
    from dugmr.envs import make_env
    from dugmr.sim.robot import command_to_action
    from dugmr.stages.evaluate import batch_seed, env_requirements, resolve_world_file, select_tasks

    cfg = OmegaConf.load(run / "config.yaml")
    node = OmegaConf.create({"checkpoint": str(run / "nominal.pt")})
    cls = SwitchingController if controller == "dugm_r" else PolicyController
    req = env_requirements(cls, node, cfg)
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    world = benchmark != "procedural"
    if world:
        bm = OmegaConf.load(ROOT / "conf" / "benchmark" / f"{benchmark}.yaml")
        spec = select_tasks(bm)
        chosen = spec  # the whole benchmark batch, as stage=evaluate runs it (a batch's noise depends on its tasks)
        env_cfg.update(max_steps=max_steps, world_file=str(resolve_world_file(str(bm.world_file))))
        env_seed = batch_seed(int(bm.seeds[0]), [t["seed"] for t in chosen])  # the first evaluation seed
        n = len(chosen)
    else:
        env_cfg.update(max_steps=max_steps)
        env_seed, n = seed, len(tasks)
    env = make_env(
        num_envs=n,
        observation=req["observation"],
        seed=env_seed,
        config=env_cfg,
        observation_config=req["observation_config"],
        tracker_config=req["tracker_config"],
    )
    env.set_seed(env_seed)
    td = env.reset(
        TensorDict({"task_id": torch.tensor([t["task"] for t in chosen])}, batch_size=[n]) if world else None
    )
    if controller == "dugm_r":
        ctrl = SwitchingController.from_artifacts(
            run / "nominal.pt",
            run / "rvf.pt",
            run / "recovery.pt",
            run / "thresholds.json",
            env=env,
            observation=req["observation"],
        )
    else:
        ctrl = PolicyController(load_policy(run / "nominal.pt", req["observation"], env))
    base = env.base_env
    st = base.world_state()
    if world and st["task_id"].tolist() != [t["task"] for t in chosen]:
        raise RuntimeError("the env did not run the requested tasks")
    geo = [
        {
            "seg": st["segments"][i][st["seg_mask"][i]].clone(),
            "circ": st["circles"][i][st["circ_mask"][i]].clone(),
            "goal": st["goal"][i].clone(),
        }
        for i in range(n)
    ]
    idle = command_to_action(torch.zeros(n, 2), base.cfg.robot).clamp(-1.0, 1.0).to(torch.float32)
    xs, scores, active, peds, pmask = [], [], [], [], []
    outcome = torch.zeros(n, dtype=torch.long)
    steps = torch.full((n,), max_steps)
    with torch.no_grad():
        for t in range(max_steps):
            st = base.world_state()
            xs.append(st["pose"][:, :2].clone())
            peds.append(st["ped_pos"].clone())
            pmask.append(st["ped_mask"].clone())
            out = ctrl(td.select(*ctrl.in_keys, strict=False))
            scores.append(out.get("rvf_score").clone() if "rvf_score" in out.keys() else torch.full((n,), float("nan")))
            active.append(
                out.get("recovery_active").clone()
                if "recovery_active" in out.keys()
                else torch.zeros(n, dtype=torch.bool)
            )
            # a slot whose episode ended idles (zero command), as in stage=evaluate: a finished slot that kept
            # driving would draw other noise from the batch's random stream and change the others' episodes
            td.set("action", torch.where((outcome == 0)[:, None], out.get("action").to(torch.float32), idle))
            td = env.step(td)
            nxt = td.get("next")
            running = outcome == 0
            for code, key in ((1, "success"), (2, "collision"), (3, "timeout")):
                hit = running & nxt.get(key).reshape(n)
                outcome[hit] = code
                steps[hit] = t + 1
            if bool((outcome > 0).all()):
                break
            td = env.step_mdp(td)
    env.close()
    idx = list(range(n)) if world else tasks
    act = torch.stack(active, 1)
    act &= torch.arange(act.shape[1])[None, :] < steps[:, None]  # a finished slot idles: not counted
    return {
        "xy": torch.stack(xs, 1),
        "score": torch.stack(scores, 1),
        "active": act,
        "peds": torch.stack(peds, 1),
        "pmask": torch.stack(pmask, 1),
        "outcome": outcome,
        "steps": steps,
        "geo": geo,
        "slots": idx,
    }


NAMES = {0: "running", 1: "success", 2: "collision", 3: "timeout"}


def draw(ax, res: dict, slot: int, title: str, coloured: bool) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    g = res["geo"][slot]
    for x1, y1, x2, y2 in g["seg"].tolist():
        ax.plot([x1, x2], [y1, y2], color="black", lw=1.2)
    for x, y, r in g["circ"].tolist():
        ax.add_patch(plt.Circle((x, y), r, color="0.6"))
    T = int(res["steps"][slot])
    peds, pm = res["peds"][slot, :T].numpy(), res["pmask"][slot, 0].numpy()
    for j in np.flatnonzero(pm):
        pts = peds[:, j]
        ax.scatter(
            pts[::5, 0], pts[::5, 1], c=np.linspace(0.85, 0.35, len(pts[::5])), cmap="Greys", vmin=0, vmax=1, s=5
        )
    xy = res["xy"][slot, :T].numpy()
    if coloured:
        seg = np.stack([xy[:-1], xy[1:]], axis=1)
        score = res["score"][slot, : T - 1].numpy()
        act = res["active"][slot, : T - 1].numpy()
        lc = LineCollection(seg, cmap="RdYlGn_r", norm=plt.Normalize(0, 1), linewidths=np.where(act, 4.0, 1.8))
        lc.set_array(np.nan_to_num(score))
        ax.add_collection(lc)
        plt.colorbar(lc, ax=ax, fraction=0.046, label="RVF score (thick: recovery in control)")
    else:
        ax.plot(xy[:, 0], xy[:, 1], color="tab:blue", lw=1.8)
    ax.plot(*xy[0], "o", color="tab:blue", ms=6)
    gx, gy = g["goal"].tolist()
    ax.plot(gx, gy, "*", color="tab:green", ms=14)
    if int(res["outcome"][slot]) == 2:
        ax.plot(*xy[-1], "x", color="red", ms=12, mew=3)
    ax.set_title(f"{title}: {NAMES[int(res['outcome'][slot])]} after {T / 10:.1f} s")
    ax.set_aspect("equal")
    ax.autoscale_view()


def main(argv: list[str] | None = None) -> int:
    from dugmr.cli import root_setting  # conf/config.yaml: the one definition of the validation seed

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", default=str(ROOT / "checkpoints" / "dugm"), help="directory with the four artifacts")
    ap.add_argument("--benchmark", default="procedural", help="procedural | clinical")
    ap.add_argument("--task", type=int, default=None, help="the task (procedural: env slot) to draw")
    ap.add_argument("--episodes", type=int, default=64, help="procedural: the batch (benchmark.episodes)")
    ap.add_argument(
        "--seed",
        type=int,
        default=root_setting("validation_seed"),
        help="procedural: the task set's seed (the validation set)",
    )
    ap.add_argument("--max-steps", type=int, default=None, help="default: the benchmark's (600 / 2000)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(  # runs/ by default: the committed figure is regenerated only when asked
        "--out", default=str(ROOT / "runs" / "figures" / "recovery_case.png"), help="docs/figures/... updates the docs"
    )
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = Path(a.run)
    if a.max_steps is None:
        a.max_steps = 600 if a.benchmark == "procedural" else 2000
    # The whole benchmark batch runs (as stage=evaluate runs it, so outcomes match its episodes.jsonl)
    if a.benchmark == "procedural":
        tasks = list(range(a.episodes))
    else:
        bm = OmegaConf.load(ROOT / "conf" / "benchmark" / f"{a.benchmark}.yaml")
        from dugmr.stages.evaluate import select_tasks

        tasks = [t["task"] for t in select_tasks(bm)]
    nom = rollout(run, "policy", a.benchmark, tasks, a.max_steps, a.seed)
    rec = rollout(run, "dugm_r", a.benchmark, tasks, a.max_steps, a.seed)
    if a.task is not None:
        if a.task not in tasks:
            raise SystemExit(f"--task {a.task} is not a task of {a.benchmark} ({tasks[0]}..{tasks[-1]})")
        slot, why = tasks.index(a.task), "given"
    else:
        saved = [i for i in range(len(tasks)) if int(nom["outcome"][i]) == 2 and int(rec["outcome"][i]) == 1]
        if saved:
            slot, why = saved[0], f"first of {len(saved)} tasks where nominal collides and DUGM-R succeeds"
        else:
            slot = int(rec["active"].sum(1).argmax())
            why = "no task saved by recovery: the one with the most recovery steps"
    print(
        f"plot_recovery_case: task {tasks[slot]} ({why}); "
        f"nominal {NAMES[int(nom['outcome'][slot])]}, DUGM-R {NAMES[int(rec['outcome'][slot])]}, "
        f"recovery steps {int(rec['active'][slot].sum())}"
    )
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    draw(axes[0], nom, slot, "nominal only", coloured=False)
    draw(axes[1], rec, slot, "DUGM-R", coloured=True)
    shown = run.resolve().relative_to(ROOT) if run.resolve().is_relative_to(ROOT) else run
    fig.suptitle(f"{a.benchmark} task {tasks[slot]}, artifacts {shown}")
    fig.tight_layout()
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"plot_recovery_case: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
