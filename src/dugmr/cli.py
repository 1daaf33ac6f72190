"""The ``dugmr`` command: one Hydra app, the stage chosen by ``stage=<name>`` through its ``_target_``.

dugmr                                   # default stage (demo)
dugmr stage=demo env.max_steps=300      # any config field can be overridden
dugmr -m env.pedestrians.count=[3,3],[5,5] seed=0,1   # Hydra multirun

A user error (:class:`dugmr.errors.DugmrUserError`: a config value out of range, a missing or invalid world
file, checkpoint or data file) is printed as one line ``dugmr: error: <message>`` on stderr and the command
exits with status 2; ``HYDRA_FULL_ERROR=1`` shows its traceback instead. Any other exception is a bug and
keeps Hydra's traceback (exit status 1), as do Hydra's own composition errors (an unknown override key).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import hydra
from hydra.utils import get_method
from omegaconf import DictConfig, OmegaConf

from dugmr.errors import DugmrUserError


def conf_dir() -> str:
    """Hydra's config directory: ``DUGMR_CONF`` if set, else the checkout's ``conf/`` (the repository root, for
    an editable install or ``PYTHONPATH=src``), else the copy a wheel ships as ``dugmr/conf`` (setup.py)."""
    if os.environ.get("DUGMR_CONF"):
        return os.environ["DUGMR_CONF"]
    checkout = Path(__file__).resolve().parents[2] / "conf"
    if (checkout / "config.yaml").is_file():
        return str(checkout)
    return str(Path(__file__).resolve().parent / "conf")


CONF_DIR = conf_dir()


def root_setting(key: str) -> Any:
    """A top-level value of ``conf/config.yaml`` (e.g. ``validation_seed``), for scripts run outside Hydra: they
    read the same definition the stages interpolate."""
    value = OmegaConf.select(OmegaConf.load(Path(CONF_DIR, "config.yaml")), key)
    if value is None:
        raise KeyError(f"{key}: not a setting of {Path(CONF_DIR, 'config.yaml')}")
    return value


def run_stage(cfg: DictConfig) -> dict[str, Any]:
    """Call the stage's ``run(cfg)`` named by ``stage._target_`` (no if/elif dispatch), once its node has
    passed its schema (``dugmr.stages.schema``): an unknown or out-of-range ``stage.*`` field fails here,
    before the stage writes anything."""
    if "stage" not in cfg or "_target_" not in cfg.stage:
        raise ValueError("config has no stage._target_; choose a stage with stage=<name> (see conf/stage/)")
    from dugmr.stages.schema import check_stage  # imports torch: not needed for --help or --cfg

    check_stage(cfg)
    return get_method(cfg.stage._target_)(cfg)


#: exit status of a user error (argparse's convention for bad usage); a bug exits 1 through Hydra
USER_ERROR_STATUS = 2


def _full_error() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR", "") not in ("", "0")


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def _main(cfg: DictConfig) -> None:
    try:
        run_stage(cfg)
    except DugmrUserError as e:
        if _full_error():
            raise
        # SystemExit is not an Exception: it passes Hydra's error reporting, which would print a traceback
        print(f"dugmr: error: {e}", file=sys.stderr, flush=True)
        raise SystemExit(USER_ERROR_STATUS) from None


def main() -> None:
    if not Path(CONF_DIR, "config.yaml").is_file():
        print(f"dugmr: error: no config at {CONF_DIR}; set DUGMR_CONF to a conf/ directory", file=sys.stderr)
        raise SystemExit(USER_ERROR_STATUS)
    _main()


if __name__ == "__main__":
    main()
