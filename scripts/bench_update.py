"""The PPO update alone (issue 20: make it cheaper without changing what it computes): one collected batch,
the nominal stage's ``ppo_epochs`` on it, with the grid encoder's channels-last backward on and off.

    python scripts/bench_update.py                          # DUGM, default config, 3 rounds, 1 thread
    python scripts/bench_update.py --rounds 5 observation=ogm_v2 stage.num_threads=2

Builds ``stage=nominal`` in a temporary run directory, collects one batch (``stage.frames_per_batch``
env-steps with the untrained actor) and computes its advantages, then times ``optimize`` (``ppo.epochs``
passes of ``ppo.minibatch_size`` minibatches, Adam, gradient clipping) on copies of the same networks and the
same batch, alternating the two layouts ``--rounds`` times (one warm-up call each first). Both layouts start
from identical weights and minibatch order, so the script also prints how far their updated weights ended
apart (the largest relative difference over all tensors; 3.6e-3 on 2026-12-17, AMD EPYC: the float-sum order,
amplified by Adam's normalised steps where gradients are near zero). Prints a Markdown table; ``--json`` also writes it.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from dugmr.benchmark.machine import cpu_model  # noqa: E402
from dugmr.models.encoders import GridEncoder  # noqa: E402
from dugmr.stages.nominal_ppo import NominalPPO  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3, help="alternating on/off pairs (default 3)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. observation=ogm stage.num_threads=2")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds={args.rounds} must be >= 1")

    with tempfile.TemporaryDirectory() as tmp, initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        overrides = ["stage=nominal", "observation=dugm", "stage.num_threads=1", "stage.progress=false"]
        cfg = compose(config_name="config", overrides=[*overrides, *args.overrides, f"run_dir={tmp}/run"])
        stage = NominalPPO(cfg)
        stage.setup()
        stage.make_collector(int(cfg.stage.frames_per_batch))
        batch = next(iter(stage.collector))
        stage.collector.shutdown()
        stage.loss_module = stage.make_loss()
        stage.compute_advantage(batch)
        flat = batch.reshape(-1)
        start = copy.deepcopy(stage.loss_module.state_dict())

        def one(channels_last: bool) -> tuple[float, dict[str, torch.Tensor]]:
            GridEncoder.channels_last_backward = channels_last
            stage.loss_module.load_state_dict(start)
            stage.optim = stage.make_optimizer()
            stage.generator = torch.Generator().manual_seed(0)
            t = time.perf_counter()
            stage.optimize(flat)
            return time.perf_counter() - t, {k: v.detach().clone() for k, v in stage.loss_module.state_dict().items()}

        one(True), one(False)  # warm-up: allocator, oneDNN primitive caches
        times: dict[bool, list[float]] = {True: [], False: []}
        weights: dict[bool, dict[str, torch.Tensor]] = {}
        for _ in range(args.rounds):
            for layout in (False, True):
                s, weights[layout] = one(layout)
                times[layout].append(s)
        GridEncoder.channels_last_backward = True
        w_on, w_off = weights[True], weights[False]
        rel = max(
            float((w_on[k] - w_off[k]).norm() / max(float(w_off[k].norm()), 1e-12))
            for k in w_off
            if w_off[k].is_floating_point()
        )
        stage.unlock()

    ppo = cfg.stage.ppo
    med = {k: statistics.median(v) for k, v in times.items()}
    print(
        f"PPO update: {cfg.observation.name}, {flat.shape[0]} env-steps, {ppo.epochs} epochs x minibatch "
        f"{ppo.minibatch_size}, {torch.get_num_threads()} thread(s), {cpu_model()}, torch {torch.__version__}\n"
    )
    print("| grid encoder backward | s / update (median) | per round | speed-up |")
    print("| --- | ---: | --- | ---: |")
    for layout, label in ((False, "NCHW (before)"), (True, "channels-last (default)")):
        per = ", ".join(f"{s:.2f}" for s in times[layout])
        print(f"| {label} | {med[layout]:.2f} | {per} | {med[False] / med[layout]:.2f}x |")
    print(f"\nlargest relative weight difference after one update, on vs off: {rel:.2e}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps({"seconds": {"nchw": times[False], "channels_last": times[True]}, "rel_weight_diff": rel})
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
