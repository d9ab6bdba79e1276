"""Writes that fail (a full disk) leave the earlier file as it was and nothing half-written."""

import errno
import json

import numpy as np
import pytest

from vtsrl import files


def disk_full_after(fraction: float, payload: bytes):
    def write(tmp):
        tmp.write_bytes(payload[: int(len(payload) * fraction)])
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp))

    return write


@pytest.mark.parametrize("fraction", [0.0, 0.5, 1.0])
def test_a_write_that_fails_leaves_the_earlier_file_and_no_temporary(tmp_path, fraction):
    target = tmp_path / "eval.json"
    target.write_text('{"kept": true}')
    with pytest.raises(OSError, match="No space left"):
        files.atomic_write(target, disk_full_after(fraction, b'{"new": 1}' * 100))
    assert json.loads(target.read_text()) == {"kept": True}
    assert [p.name for p in tmp_path.iterdir()] == ["eval.json"]


def test_a_write_replaces_the_file_whole(tmp_path):
    target = tmp_path / "a.json"
    files.write_json_atomic(target, {"b": [1, 2]})
    files.write_json_atomic(target, {"c": 3})
    assert json.loads(target.read_text()) == {"c": 3} and [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_a_policy_save_on_a_full_disk_keeps_the_earlier_policy(tmp_path, monkeypatch):
    """A policy's np.savez runs out of space half-way: the policy from before is still whole."""
    import vtsrl.trainer as trainer

    target = tmp_path / "policy.npz"
    np.savez(target, earlier=np.arange(3))
    real_savez = np.savez

    def savez_then_full(path, **arrays):
        real_savez(path, **arrays)
        with open(path, "r+b") as f:
            f.truncate(100)
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(trainer.np, "savez", savez_then_full)
    with pytest.raises(OSError):
        files.atomic_write(target, lambda tmp: trainer.np.savez(tmp, weights=np.ones(1000)), ".npz")
    monkeypatch.undo()
    with np.load(target) as kept:
        assert kept.files == ["earlier"] and kept["earlier"].tolist() == [0, 1, 2]
    assert [p.name for p in tmp_path.iterdir()] == ["policy.npz"]


def test_a_torn_last_row_of_a_jsonl_is_left_out(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"iteration": 1}\n{"iteration": 2}\n{"iterat')
    assert files.read_jsonl(path) == [{"iteration": 1}, {"iteration": 2}]
    assert files.read_jsonl(tmp_path / "none.jsonl") == []
