"""Smoke tests of the ``dugmr`` CLI with tiny overrides (the demo stage end to end)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_demo_stage_writes_gif_and_table(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "dugmr.cli",
        f"run_dir={tmp_path}",
        "stage.max_steps=15",
        "stage.bench_batches=[2]",
        "stage.bench_steps=5",
        f"hydra.run.dir={tmp_path}/hydra",
    ]
    proc = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "WANDB_MODE": "disabled"},
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "env-steps/s" in proc.stdout
    result = json.loads((tmp_path / "demo.json").read_text())
    assert result["episode_steps"] >= 1
    gif = tmp_path / "episode.gif"
    assert gif.stat().st_size > 1000 and gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert (tmp_path / "config.yaml").is_file()


def _cli(tmp_path, *overrides, env=None):
    cmd = [sys.executable, "-m", "dugmr.cli", f"run_dir={tmp_path}", *overrides, f"hydra.run.dir={tmp_path}/hydra"]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)


def test_unknown_stage_field_fails_loudly(tmp_path):
    # A misspelt field of the stage node (total_frames): Hydra's struct config refuses it before the stage runs.
    proc = _cli(tmp_path, "stage=nominal", "stage.total_frame=5")
    assert proc.returncode != 0
    assert "stage.total_frame" in proc.stderr
    assert not (tmp_path / "checkpoints").exists()  # nothing trained


def test_added_unknown_stage_field_fails_loudly(tmp_path):
    # Added with Hydra's "+" the unknown field gets past Hydra; the stage's schema refuses it at dispatch.
    proc = _cli(
        tmp_path,
        "+stage.not_a_field=5",
        "stage.max_steps=15",
        "stage.bench_batches=[2]",
        "stage.bench_steps=5",
        env={**os.environ, "WANDB_MODE": "disabled"},
    )
    assert proc.returncode != 0
    assert "stage.not_a_field" in proc.stderr
    assert not (tmp_path / "demo.json").exists() and not (tmp_path / "episode.gif").exists()


def test_env_out_of_range_fails_loudly(tmp_path):
    proc = _cli(tmp_path, "env.robot.radius=-1")
    assert proc.returncode != 0
    assert "robot.radius" in proc.stderr


# --- user errors: one message, exit status 2, no traceback (unless HYDRA_FULL_ERROR=1) -----------------


def _user_error(proc, *needles):
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-3000:])
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("dugmr: error: "), proc.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_out_of_range_config_is_one_message_and_exit_2(tmp_path):
    env = {**os.environ, "WANDB_MODE": "disabled", "HYDRA_FULL_ERROR": "0"}
    _user_error(_cli(tmp_path, "env.dt=0", env=env), "env.dt", "(0.0, 1.0]")
    # with HYDRA_FULL_ERROR=1 the same error shows its traceback
    full = _cli(tmp_path, "env.dt=0", env={**env, "HYDRA_FULL_ERROR": "1"})
    assert full.returncode != 0 and "Traceback" in full.stderr and "ConfigError" in full.stderr


def test_missing_or_damaged_checkpoint_is_one_message_and_exit_2(tmp_path):
    env = {**os.environ, "WANDB_MODE": "disabled", "HYDRA_FULL_ERROR": "0"}
    missing = tmp_path / "nope.pt"
    _user_error(
        _cli(tmp_path, "stage=evaluate", "controller=policy", f"controller.checkpoint={missing}", env=env), str(missing)
    )
    damaged = tmp_path / "damaged.pt"
    damaged.write_bytes((ROOT / "checkpoints" / "dugm" / "nominal.pt").read_bytes()[:5000])
    _user_error(
        _cli(tmp_path, "stage=evaluate", "controller=policy", f"controller.checkpoint={damaged}", env=env), str(damaged)
    )
