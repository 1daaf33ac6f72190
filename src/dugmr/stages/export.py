"""``dugmr stage=export``: the ONNX bundle of a DUGM-R run (``deploy/export.py``).

dugmr stage=export run_dir=runs/dugm_r                    # exports runs/dugm_r/onnx/
dugmr stage=export stage.checkpoint=checkpoints/dugm      # the committed artifacts -> <run_dir>/onnx/
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from dugmr.deploy.export import export_bundle


def run(cfg: DictConfig) -> dict[str, Any]:
    st = cfg.stage
    run_dir = Path(str(cfg.run_dir))
    src = Path(str(st.checkpoint)) if st.get("checkpoint") else run_dir
    if not (src / "nominal.pt").is_file():
        raise FileNotFoundError(
            f"stage=export: {src} holds no nominal.pt; give a DUGM-R run directory with run_dir=<dir> or "
            "stage.checkpoint=<dir> (nominal.pt, rvf.pt, recovery.pt, thresholds.json, config.yaml)"
        )
    out = Path(str(st.out)) if st.get("out") else run_dir / "onnx"
    manifest = export_bundle(src, out, recovery=st.get("recovery"), check_samples=int(st.get("check_samples", 64)))
    diffs = ", ".join(f"{n} {f['max_abs_diff_vs_torch']:.2g}" for n, f in manifest["networks"].items())
    print(f"export: {src} -> {out} ({', '.join(manifest['networks'])}); max |torch - onnxruntime|: {diffs}", flush=True)
    return manifest
