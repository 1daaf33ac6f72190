"""Stages of the pipeline; each module exposes ``run(cfg) -> dict`` and is chosen by ``stage=<name>``."""
