"""Packaging that pyproject.toml cannot state: the repository's top-level ``conf/`` (Hydra's config tree,
kept at the top as the design requires) ships inside the wheel as the package data ``dugmr/conf/``, so that
an installed ``dugmr`` runs without the checkout (``dugmr.cli`` falls back to it when no ``conf/`` is beside
the sources). Everything else is in pyproject.toml."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages("src"), "dugmr.conf"],
    package_dir={"": "src", "dugmr.conf": "conf"},
    package_data={"dugmr": ["worlds/*.yaml", "py.typed"], "dugmr.conf": ["*.yaml", "**/*.yaml"]},
)
