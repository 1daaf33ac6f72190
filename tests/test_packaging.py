"""The wheel is self-contained: built from the sources, installed without the checkout, ``dugmr`` finds the
Hydra config it ships (``dugmr/conf``, setup.py) and composes the default job from a directory outside the
checkout."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_installed_wheel_runs_without_the_checkout(tmp_path):
    src = tmp_path / "src_tree"  # build from a copy: an in-tree build would leave build/ in the checkout
    src.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for name in ("src", "conf"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    dist = tmp_path / "dist"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", dist, src], check=True, timeout=300)
    (wheel,) = dist.glob("dugmr-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {f"dugmr/conf/{p.relative_to(ROOT / 'conf').as_posix()}" for p in (ROOT / "conf").rglob("*.yaml")}
    assert shipped and shipped <= names, sorted(shipped - names)[:5]
    assert "dugmr/worlds/clinical.yaml" in names
    target = tmp_path / "site"
    subprocess.run([*pip, "install", "--no-deps", "--target", target, wheel], check=True, timeout=300)

    outside = tmp_path / "elsewhere"
    outside.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("DUGMR_CONF", "PYTHONPATH")}
    env |= {"PYTHONPATH": str(target), "WANDB_MODE": "disabled"}

    def run(*args):
        return subprocess.run(
            [sys.executable, *args], cwd=outside, env=env, capture_output=True, text=True, timeout=300
        )

    where = run("-c", "import dugmr, dugmr.cli as c; print(dugmr.__file__); print(c.CONF_DIR)")
    assert where.returncode == 0, where.stderr[-2000:]
    module, conf = where.stdout.split()
    assert Path(module).is_relative_to(target) and Path(conf) == target / "dugmr" / "conf"
    helped = run("-m", "dugmr.cli", "--help")
    assert helped.returncode == 0, helped.stderr[-2000:]
    assert "stage: " in helped.stdout and "nominal" in helped.stdout  # the config groups it found
    job = run("-m", "dugmr.cli", "--cfg", "job", "stage=nominal", "observation=dugm")
    assert job.returncode == 0, job.stderr[-2000:]
    assert "_target_: dugmr.stages.nominal_ppo.run" in job.stdout and "name: dugm" in job.stdout
