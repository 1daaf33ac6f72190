"""The ``dugmr`` command: one Hydra app, the stage chosen by ``stage=<name>`` through its ``_target_``.

dugmr                                   # default stage (demo)
dugmr stage=demo env.max_steps=300      # any config field can be overridden
dugmr -m env.pedestrians.count=[3,3],[5,5] seed=0,1   # Hydra multirun
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import hydra
from hydra.utils import get_method
from omegaconf import DictConfig, OmegaConf

# conf/ sits at the repository root (the package is installed editable); DUGMR_CONF overrides it.
CONF_DIR = os.environ.get("DUGMR_CONF", str(Path(__file__).resolve().parents[2] / "conf"))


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


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def _main(cfg: DictConfig) -> None:
    run_stage(cfg)


def main() -> None:
    if not Path(CONF_DIR, "config.yaml").is_file():
        raise SystemExit(f"dugmr: no config at {CONF_DIR}; set DUGMR_CONF to the repository's conf/ directory")
    _main()


if __name__ == "__main__":
    main()
