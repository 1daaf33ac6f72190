"""What one stage hands the next: checkpoints written atomically and read back with their checks, and the
loaders of the artifacts (docs/training.md, docs/risk.md).

    atomic_save          ``torch.save`` that a crash cannot tear (``nominal.pt``, ``rvf.pt``, ``recovery.pt``,
                         ``checkpoints/*.pt``)
    load_checkpoint      a checkpoint, checked against the observation type and the config hash it was made for
    load_policy          the actor of ``nominal.pt`` (or ``recovery.pt``, a ``latest.pt``) for an env
    load_rvf             the RVF of ``rvf.pt`` as a module writing ``rvf_logit``
    load_thresholds      ``thresholds.json`` of ``stage=calibrate``, refused when it holds no feasible choice
    adopt_policy_config  a config with the env, observation, tracker and model sections of the policy's run

Every checkpoint holds ``version`` (:data:`CHECKPOINT_VERSION`), ``stage``, ``observation``, ``config_hash``
(``dugmr.stages.common.config_hash`` of the sections in :data:`SECTIONS`) and ``model`` besides its weights;
what each stage adds is written by the stage itself (``policy_checkpoint`` of ``stages/ppo_loop.py`` for the
PPO stages, ``rvf_checkpoint`` of ``stages/rvf_train.py``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase

from dugmr.models import make_actor, make_rvf

CHECKPOINT_VERSION = 1

#: the config sections that fix what a network sees and is: a policy's artifacts are made with its own
SECTIONS = ("env", "observation", "perception", "model")


# --- checkpoints --------------------------------------------------------------------------------------


def atomic_save(obj: Any, path: str | Path) -> Path:
    """``torch.save`` to a temporary file in the same directory, flush, fsync, then rename over ``path``.

    A ``kill -9`` at any moment leaves either the old file or the new one, never a torn one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # an exception (Ctrl-C) leaves no temporary file; a kill -9 leaves one,
        raise  # which dugmr.rundir.clean_stale_tmp removes when the run is opened again
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # the rename itself survives a power cut
    finally:
        os.close(dir_fd)
    return path


def load_checkpoint(
    path: str | Path, observation: str | None = None, config_hash: str | None = None, map_location: Any = "cpu"
) -> dict[str, Any]:
    """Load a checkpoint written by a stage and check what it was made for.

    Raises:
        ValueError: the checkpoint was trained on another observation type than ``observation`` (the message
            names both), or its config hash differs from ``config_hash``.
    """
    ckpt = torch.load(path, map_location=map_location, weights_only=False)
    had = ckpt.get("observation")
    if observation is not None and had != observation:
        raise ValueError(
            f"checkpoint {path} was trained with observation '{had}', but observation '{observation}' was "
            "requested; load it with the same observation type"
        )
    if config_hash is not None and ckpt.get("config_hash") != config_hash:
        raise ValueError(
            f"checkpoint {path} has config hash {str(ckpt.get('config_hash'))[:12]} but this config hashes to "
            f"{config_hash[:12]}: env, observation, tracker or model settings differ"
        )
    return ckpt


# --- the artifacts of the stages ----------------------------------------------------------------------


def load_policy(path: str | Path, observation: str, env: EnvBase, config_hash: str | None = None) -> torch.nn.Module:
    """The trained actor of ``nominal.pt`` (or a ``latest.pt``) for ``env``; fails on another observation type."""
    ckpt = load_checkpoint(path, observation=observation, config_hash=config_hash)
    actor = make_actor(env.observation_spec, env.action_spec, ckpt["model"])
    actor.load_state_dict(ckpt["actor"])
    return actor


def load_rvf(path: str | Path, observation: str | None = None, config_hash: str | None = None) -> torch.nn.Module:
    """The RVF of ``rvf.pt`` as a ``TensorDictModule`` writing ``rvf_logit`` (sigmoid -> uncalibrated score)."""
    ckpt = load_checkpoint(path, observation=observation, config_hash=config_hash)
    shapes = ckpt["observation_shapes"]
    spec = Composite(observation=Composite({k: Unbounded(shape=tuple(v)) for k, v in shapes.items()}))
    rvf = make_rvf(spec, ckpt["model"])
    rvf.load_state_dict(ckpt["rvf"])
    return rvf.eval()


def load_thresholds(path: str | Path) -> dict[str, Any]:
    """thresholds.json; raises when it records no feasible choice and no fallback."""
    out = json.loads(Path(path).read_text())
    if out.get("eps_on") is None:
        raise ValueError(f"{path}: calibration found no feasible threshold (feasible: false); see its 'closest'")
    return out


# --- the policy's run config --------------------------------------------------------------------------


def policy_run_config(policy: Path, setting: str | None) -> Path | None:
    """The ``config.yaml`` of the run that trained ``policy`` (``auto``: beside it or one level up)."""
    if setting in (None, "none", "null", ""):
        return None
    if setting != "auto":
        return Path(str(setting))
    for d in (policy.parent, policy.parent.parent):
        if (d / "config.yaml").is_file():
            return d / "config.yaml"
    return None


def adopt_policy_config(cfg: DictConfig, policy: Path, setting: str | None) -> tuple[DictConfig, Path | None]:
    """``cfg`` with env, observation, perception and model taken from the policy's run config (when found):
    the dataset must be made with the observations the policy was trained on."""
    src = policy_run_config(policy, setting)
    if src is None:
        return cfg, None
    saved = OmegaConf.load(src)
    cfg = cfg.copy()
    OmegaConf.set_struct(cfg, False)
    for k in SECTIONS:
        if k in saved:
            cfg[k] = saved[k]  # type: ignore[index]  # cfg is a DictConfig
    return cfg, src
