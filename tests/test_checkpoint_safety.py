"""Checkpoints are read without running code (weights_only) and refused with a clear error naming the file
when they would need code, are truncated or have flipped bytes; the committed checkpoints still load."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from dugmr.artifacts import atomic_save, load_checkpoint, load_rvf, read_checkpoint
from dugmr.errors import CheckpointError, DugmrUserError, MissingFileError
from dugmr.stages.common import rng_state

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "checkpoints" / "dugm"


class _Payload:
    """Unpickling this calls ``os.makedirs(marker)``: code execution, visible as a new directory."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (os.makedirs, (self.marker,))


def test_a_checkpoint_that_would_run_code_is_refused_and_the_code_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"version": 1, "actor": {"w": torch.zeros(2)}, "x": _Payload(marker)}, path)
    # The payload is live: full unpickling would create the marker (checked on a copy, then removed).
    torch.load(path, weights_only=False)
    assert marker.is_dir()
    marker.rmdir()
    with pytest.raises(CheckpointError, match="refused") as e:
        load_checkpoint(path)
    assert str(path) in str(e.value) and "makedirs" in str(e.value)
    assert not marker.exists()
    assert isinstance(e.value, DugmrUserError)


def test_truncated_and_flipped_checkpoints_name_the_file(tmp_path):
    src = tmp_path / "good.pt"
    atomic_save({"version": 1, "w": torch.arange(20000, dtype=torch.float32)}, src)
    data = src.read_bytes()
    assert read_checkpoint(src)["w"].sum() == torch.arange(20000, dtype=torch.float32).sum()
    bad = tmp_path / "bad.pt"
    cases = {"truncated": data[: len(data) // 2], "empty": b""}
    # flips in the pickle, in the weights (torch itself would load these silently), in a member's local header
    # and in the central directory (a flip in a field no reader uses, e.g. "version made by", is harmless)
    pickle_at = data.index(b"data.pkl") + 40
    for i in (pickle_at, len(data) // 3, len(data) // 2, data.index(b"PK\x03\x04", 100), data.rindex(b"PK\x01\x02")):
        d = bytearray(data)
        for k in range(8):
            d[i + k] ^= 0xA5
        cases[f"flipped at {i}"] = bytes(d)
    for name, content in cases.items():
        bad.write_bytes(content)
        with pytest.raises(CheckpointError) as e:
            load_checkpoint(bad)
        assert str(bad) in str(e.value), name


def test_missing_file_and_wrong_content_are_user_errors(tmp_path):
    with pytest.raises(MissingFileError, match="no_such.pt"):
        load_checkpoint(tmp_path / "no_such.pt")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="holds a list"):
        load_checkpoint(tmp_path / "list.pt")
    torch.save({"version": 1}, tmp_path / "bare.pt")
    with pytest.raises(CheckpointError, match="lacks"):
        load_rvf(tmp_path / "bare.pt")
    (tmp_path / "text.pt").write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="text.pt"):
        load_checkpoint(tmp_path / "text.pt")


def test_rng_state_of_latest_checkpoints_round_trips(tmp_path):
    # latest.pt keeps numpy's RNG state (a uint32 ndarray): the one non-tensor type allowlisted.
    np.random.seed(123)  # noqa: NPY002 - the global generator rng_state saves
    state = rng_state()
    atomic_save({"rng": state}, tmp_path / "latest.pt")
    back = read_checkpoint(tmp_path / "latest.pt")["rng"]
    np.random.set_state(back["numpy"])  # noqa: NPY002
    a = np.random.rand(3)  # noqa: NPY002
    np.random.set_state(state["numpy"])  # noqa: NPY002
    assert np.array_equal(a, np.random.rand(3))  # noqa: NPY002
    assert back["python"] == state["python"] and torch.equal(back["torch"], state["torch"])
    # an object array is not a plain numeric array: refused
    torch.save({"a": np.array([object()], dtype=object)}, tmp_path / "obj.pt")
    with pytest.raises(CheckpointError, match="refused"):
        read_checkpoint(tmp_path / "obj.pt")


@pytest.mark.parametrize("name", ["nominal.pt", "recovery.pt", "rvf.pt"])
def test_committed_checkpoints_load_safely(name):
    ckpt = load_checkpoint(COMMITTED / name, observation="dugm")
    assert ckpt["config_hash"].startswith("9ddc6a2812dd")


def test_committed_rvf_builds():
    rvf = load_rvf(COMMITTED / "rvf.pt", observation="dugm")
    assert sum(p.numel() for p in rvf.parameters()) == 117_489
