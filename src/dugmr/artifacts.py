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


_TD, _ND, _OBJ = "__tensordict__", "__ndarray__", "__dugmr_object__"


def to_plain(x: Any) -> Any:
    """``x`` as tensors, numbers, strings and plain containers, so that a weights-only load can read it back
    (:func:`from_plain`): the resume state of a collector holds TensorDicts, numpy arrays and dugmr's own
    objects (the tracker's state, the recovery assembler), none of which a weights-only unpickler may build.
    An object is kept as its class name and attributes and rebuilt only if the class is dugmr's own."""
    from tensordict import TensorDictBase

    if x is None or isinstance(x, (bool, int, float, str, torch.Tensor)):
        return x
    if isinstance(x, TensorDictBase):
        return {_TD: to_plain(x.to_dict()), "batch_size": list(x.batch_size)}
    if isinstance(x, np.ndarray):
        if x.dtype == object:
            raise TypeError("to_plain: an object array cannot be saved as plain data")
        return {_ND: torch.from_numpy(np.ascontiguousarray(x).copy())}
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        return {k: to_plain(v) for k, v in x.items()}
    if isinstance(x, list):
        return [to_plain(v) for v in x]
    if isinstance(x, tuple):
        return tuple(to_plain(v) for v in x)
    cls = type(x)
    if cls.__module__.startswith("dugmr.") and hasattr(x, "__dict__"):
        return {_OBJ: f"{cls.__module__}:{cls.__qualname__}", "state": to_plain(vars(x))}
    raise TypeError(f"to_plain: cannot save a {cls.__module__}.{cls.__qualname__} as plain data")


def from_plain(x: Any) -> Any:
    """The inverse of :func:`to_plain`; refuses to rebuild any class that is not dugmr's own."""
    if isinstance(x, list):
        return [from_plain(v) for v in x]
    if isinstance(x, tuple):
        return tuple(from_plain(v) for v in x)
    if not isinstance(x, dict):
        return x
    if _TD in x:
        from tensordict import TensorDict

        return TensorDict(from_plain(x[_TD]), batch_size=x["batch_size"])
    if _ND in x:
        return x[_ND].numpy()
    if _OBJ in x:
        module, _, name = str(x[_OBJ]).partition(":")
        if not module.startswith("dugmr."):
            raise CheckpointError(f"checkpoint state names a class outside dugmr: {x[_OBJ]}")
        import importlib

        cls: Any = importlib.import_module(module)
        for part in name.split("."):
            cls = getattr(cls, part)
        obj = cls.__new__(cls)
        obj.__dict__.update(from_plain(x["state"]))
        return obj
    return {k: from_plain(v) for k, v in x.items()}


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


def load_weights(module: torch.nn.Module, state: Any, path: str | Path, key: str) -> None:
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
    load_weights(actor, ckpt["actor"], path, "actor")
    return actor


def load_rvf(path: str | Path, observation: str | None = None, config_hash: str | None = None) -> torch.nn.Module:
    """The RVF of ``rvf.pt`` as a ``TensorDictModule`` writing ``rvf_logit`` (sigmoid -> uncalibrated score)."""
    ckpt = load_checkpoint(
        path, observation=observation, config_hash=config_hash, require=("model", "rvf", "observation_shapes")
    )
    shapes = ckpt["observation_shapes"]
    spec = Composite(observation=Composite({k: Unbounded(shape=tuple(v)) for k, v in shapes.items()}))
    rvf = make_rvf(spec, ckpt["model"])
    load_weights(rvf, ckpt["rvf"], path, "rvf")
    return rvf.eval()


def load_thresholds(path: str | Path) -> dict[str, Any]:
    """thresholds.json; raises when it is missing or not JSON, or records no feasible choice and no fallback.

    ``eps_on`` and ``eps_return`` must be numbers (not ``true``) with ``0 <= eps_return <= eps_on <= 1``;
    ``feasible``, when present, true or false. A threshold beside ``feasible: false`` is accepted only when the
    file records ``fallback: closest`` (what ``stage=calibrate stage.fallback=closest`` writes); otherwise the
    file contradicts itself (an edited or foreign file) and is refused.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"thresholds {path}: no such file (run stage=calibrate)")
    try:
        out = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ArtifactError(f"thresholds {path}: not valid JSON ({e})") from None
    if not isinstance(out, dict):
        raise ArtifactError(f"thresholds {path}: expected a JSON object, got {type(out).__name__}")
    feasible = out.get("feasible", True)
    if not isinstance(feasible, bool):
        raise ArtifactError(f"thresholds {path}: feasible={feasible!r} must be true or false")
    if out.get("eps_on") is None:
        raise ArtifactError(
            f"thresholds {path}: calibration found no feasible threshold (feasible: false; see its 'closest'); "
            "rerun stage=calibrate with stage.fallback=closest to accept the closest"
        )
    for name in ("eps_on", "eps_return"):
        v = out.get(name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= 1.0:
            raise ArtifactError(f"thresholds {path}: {name}={v!r} must be a number in [0, 1]")
    if out["eps_return"] > out["eps_on"]:
        raise ArtifactError(
            f"thresholds {path}: eps_return={out['eps_return']} exceeds eps_on={out['eps_on']}; need "
            "0 <= eps_return <= eps_on <= 1"
        )
    if not feasible and out.get("fallback") != "closest":
        raise ArtifactError(
            f"thresholds {path}: feasible: false beside eps_on={out['eps_on']}: calibration chose no threshold, and "
            "only stage=calibrate stage.fallback=closest writes one beside feasible: false (it records fallback: "
            "closest); rerun stage=calibrate"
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
