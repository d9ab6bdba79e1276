"""A damaged latest checkpoint is never read as a carry: the restore says so and falls back to the
step before; with no intact step left it stops with a message naming the folder."""

import numpy as np
import pytest

from vtsrl import checkpoint
from vtsrl.config import Config

CONFIG = Config(dynamics="kinematic")


def carry(value: float) -> dict:
    return {"weights": np.full((64, 64), value, np.float32), "count": np.asarray(int(value), np.int32)}


@pytest.fixture
def two_steps(tmp_path):
    folder = tmp_path / "checkpoints"
    checkpoint.save(folder, 10, carry(1.0), CONFIG)
    checkpoint.save(folder, 20, carry(2.0), CONFIG)
    return folder


def largest_file(folder, step):
    return max((p for p in (folder / str(step)).rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


def test_an_intact_checkpoint_restores_its_latest_step(two_steps):
    state, step = checkpoint.restore(two_steps, carry(0.0), CONFIG)
    assert step == 20 and np.all(state["weights"] == 2.0) and int(state["count"]) == 2


@pytest.mark.parametrize("damage", ["truncated", "zeroed"])
def test_a_damaged_latest_step_falls_back_to_the_one_before(two_steps, damage, capsys):
    victim = largest_file(two_steps, 20)
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 2] if damage == "truncated" else bytes(len(data)))
    state, step = checkpoint.restore(two_steps, carry(0.0), CONFIG)
    assert step == 10 and np.all(state["weights"] == 1.0)
    assert "step 20" in capsys.readouterr().err


def test_a_step_saved_but_not_recorded_is_not_trusted(two_steps):
    """Killed between orbax's save and the manifest: the newest step has no digest yet."""
    import json

    manifest = json.loads((two_steps / checkpoint.MANIFEST).read_text())
    del manifest["digests"]["20"]
    (two_steps / checkpoint.MANIFEST).write_text(json.dumps(manifest))
    assert checkpoint.restore(two_steps, carry(0.0), CONFIG)[1] == 10


def test_no_intact_step_is_a_clear_error(two_steps):
    for step in (10, 20):
        victim = largest_file(two_steps, step)
        victim.write_bytes(bytes(victim.stat().st_size))
    with pytest.raises(checkpoint.CheckpointDamaged, match="no intact checkpoint in .*step 20.*step 10"):
        checkpoint.restore(two_steps, carry(0.0), CONFIG)


def test_a_damaged_step_reached_again_is_written_anew(two_steps):
    """After a fall back past step 20, the run reaches step 20 again: its save replaces the damaged copy."""
    victim = largest_file(two_steps, 20)
    victim.write_bytes(bytes(victim.stat().st_size))
    checkpoint.save(two_steps, 20, carry(3.0), CONFIG)
    state, step = checkpoint.restore(two_steps, carry(0.0), CONFIG)
    assert step == 20 and np.all(state["weights"] == 3.0)


def test_the_latest_intact_step_is_the_one_a_resume_continues_from(two_steps, capsys):
    assert checkpoint.latest_intact_step(two_steps) == 20
    victim = largest_file(two_steps, 20)
    victim.write_bytes(victim.read_bytes()[:10])
    assert checkpoint.latest_intact_step(two_steps) == 10 and "step 20" in capsys.readouterr().err
    assert checkpoint.latest_intact_step(two_steps.parent / "none") is None


def test_a_checkpoint_save_on_a_full_disk_keeps_the_steps_before(two_steps, monkeypatch):
    """The disk fills while orbax writes step 30: the save fails with the OS's error, and the
    resume still finds step 20 whole."""
    import errno

    import orbax.checkpoint as ocp

    def full(self, step, *args, **kwargs):
        (two_steps / f"{step}.orbax-checkpoint-tmp").mkdir()
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ocp.CheckpointManager, "save", full)
    with pytest.raises(OSError, match="No space left"):
        checkpoint.save(two_steps, 30, carry(3.0), CONFIG)
    monkeypatch.undo()
    state, step = checkpoint.restore(two_steps, carry(0.0), CONFIG)
    assert step == 20 and np.all(state["weights"] == 2.0)
