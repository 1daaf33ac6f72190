"""What one stage hands the next: checkpoints written atomically and read back with their checks, and the
loaders of the artifacts (docs/training.md, docs/risk.md).

    atomic_save          ``torch.save`` that a crash cannot tear (``nominal.pt``, ``rvf.pt``, ``recovery.pt``,
                         ``checkpoints/*.pt``)
    read_checkpoint      a checkpoint's dict, read without running code (``weights_only=True``), refused
                         when truncated or damaged (zip CRC-32)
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
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase

from dugmr.errors import ArtifactError, CheckpointError, MissingFileError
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
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # the rename itself survives a power cut
    finally:
        os.close(dir_fd)
    return path


def _safe_globals() -> list[Any]:
    """The few non-tensor types a checkpoint may hold besides tensors, numbers, strings and plain containers.

    ``latest.pt`` keeps numpy's global RNG state (``stages.common.rng_state``: a tuple around a uint32
    ``ndarray``); these rebuild a plain numeric array and can call nothing else.
    """
    core = getattr(np, "_core", None) or np.core  # numpy 2 renamed numpy.core to numpy._core
    return [core.multiarray._reconstruct, np.ndarray, np.dtype, type(np.dtype(np.uint32))]


def _check_archive(path: Path) -> None:
    """Refuse a truncated or damaged checkpoint before unpickling: ``torch.save`` writes a zip archive with a
    CRC-32 per member (torch itself does not verify them, so a flipped byte in the weights would load)."""
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path} is truncated or not a torch checkpoint ({e})") from None
    if bad is not None:
        raise CheckpointError(f"checkpoint {path} is damaged: member '{bad}' fails its CRC-32 check")


def _refusal_reason(message: str) -> str:
    """What torch's weights-only unpickler refused (the global or type), without its advice paragraphs."""
    skip = ("Weights only load failed", "(1)", "(2)", "Please file an issue", "Check the documentation")
    lines = [ln.strip() for ln in message.splitlines()]
    keep = [ln.removeprefix("WeightsUnpickler error:").strip() for ln in lines if ln and not ln.startswith(skip)]
    return " ".join(k for k in keep if k)


def read_checkpoint(path: str | Path, map_location: Any = "cpu") -> dict[str, Any]:
    """The dict saved in ``path``, read without running code: ``torch.load(weights_only=True)``.

    Only tensors, numbers, strings, plain containers and the numpy array types of :func:`_safe_globals` are
    rebuilt; a file whose unpickling would import or call anything else is refused before it runs.

    Raises:
        MissingFileError: ``path`` is not a file.
        CheckpointError: the file is truncated or damaged, needs a disallowed type, or holds no dict; the
            message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"checkpoint {path}: no such file")
    _check_archive(path)
    try:
        with torch.serialization.safe_globals(_safe_globals()):
            obj = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        reason = _refusal_reason(str(e))
        if not str(e).startswith("Weights only load failed") or not reason:
            raise CheckpointError(f"checkpoint {path} cannot be unpickled: {str(e).splitlines()[0]}") from None
        raise CheckpointError(
            f"checkpoint {path} refused: it needs more than tensors and plain data to load ({reason}); "
            "dugmr loads checkpoints with weights_only=True so that a file cannot run code"
        ) from None
    except Exception as e:  # anything else torch's reader raises on a corrupt archive
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise CheckpointError(f"checkpoint {path} is damaged or not a torch checkpoint: {msg}") from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"checkpoint {path} holds a {type(obj).__name__}, not a dict of a dugmr stage")
    return obj


def load_checkpoint(
    path: str | Path,
    observation: str | None = None,
    config_hash: str | None = None,
    map_location: Any = "cpu",
    require: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Load a checkpoint written by a stage (safely, :func:`read_checkpoint`) and check what it was made for.

    Raises:
        MissingFileError: no such file.
        CheckpointError: the file is unsafe, damaged or truncated, lacks a key of ``require``, was trained on
            another observation type than ``observation`` (the message names both), or its config hash
            differs from ``config_hash``.
    """
    ckpt = read_checkpoint(path, map_location=map_location)
    missing = [k for k in require if k not in ckpt]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {missing} (keys: {sorted(ckpt)}); is it the right artifact?")
    had = ckpt.get("observation")
    if observation is not None and had != observation:
        raise CheckpointError(
            f"checkpoint {path} was trained with observation '{had}', but observation '{observation}' was "
            "requested; load it with the same observation type"
        )
    if config_hash is not None and ckpt.get("config_hash") != config_hash:
        raise CheckpointError(
            f"checkpoint {path} has config hash {str(ckpt.get('config_hash'))[:12]} but this config hashes to "
            f"{config_hash[:12]}: env, observation, tracker or model settings differ"
        )
    return ckpt


def _load_weights(module: torch.nn.Module, state: Any, path: str | Path, key: str) -> None:
    try:
        module.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise CheckpointError(
            f"checkpoint {path}: '{key}' does not fit the network of its model config: {first}"
        ) from None


# --- the artifacts of the stages ----------------------------------------------------------------------


def load_policy(path: str | Path, observation: str, env: EnvBase, config_hash: str | None = None) -> torch.nn.Module:
    """The trained actor of ``nominal.pt`` (or a ``latest.pt``) for ``env``; fails on another observation type."""
    ckpt = load_checkpoint(path, observation=observation, config_hash=config_hash, require=("model", "actor"))
    actor = make_actor(env.observation_spec, env.action_spec, ckpt["model"])
    _load_weights(actor, ckpt["actor"], path, "actor")
    return actor


def load_rvf(path: str | Path, observation: str | None = None, config_hash: str | None = None) -> torch.nn.Module:
    """The RVF of ``rvf.pt`` as a ``TensorDictModule`` writing ``rvf_logit`` (sigmoid -> uncalibrated score)."""
    ckpt = load_checkpoint(
        path, observation=observation, config_hash=config_hash, require=("model", "rvf", "observation_shapes")
    )
    shapes = ckpt["observation_shapes"]
    spec = Composite(observation=Composite({k: Unbounded(shape=tuple(v)) for k, v in shapes.items()}))
    rvf = make_rvf(spec, ckpt["model"])
    _load_weights(rvf, ckpt["rvf"], path, "rvf")
    return rvf.eval()


def load_thresholds(path: str | Path) -> dict[str, Any]:
    """thresholds.json; raises when it is missing or not JSON, or records no feasible choice and no fallback."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"thresholds {path}: no such file (run stage=calibrate)")
    try:
        out = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ArtifactError(f"thresholds {path}: not valid JSON ({e})") from None
    if not isinstance(out, dict):
        raise ArtifactError(f"thresholds {path}: expected a JSON object, got {type(out).__name__}")
    if out.get("eps_on") is None:
        raise ArtifactError(
            f"thresholds {path}: calibration found no feasible threshold (feasible: false; see its 'closest'); "
            "rerun stage=calibrate with stage.fallback=closest to accept the closest"
        )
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
