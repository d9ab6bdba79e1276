"""The trainer end to end: a short run of each algorithm, a bit-exact resume, the evaluation cadence
of a resumed run, a checkpoint of another config refused, and stop signals that save the run."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from stopped_at_once import loop_signalled_in_chunk
from tiny_config import TINY

from vtsrl import checkpoint
from vtsrl import trainer as trainer_module
from vtsrl.config import Config
from vtsrl.stopping import stop_on_signals
from vtsrl.trainer import train


@pytest.mark.parametrize("algo", ["moseac", "seac", "sac"])
def test_short_end_to_end_run_has_finite_metrics(algo, tmp_path):
    config = Config(algo=algo, total_steps=8 * 60, **TINY)
    result = train(config, run_dir=tmp_path / algo, progress=False, tensorboard=False)
    rows = [json.loads(line) for line in (tmp_path / algo / "metrics.jsonl").read_text().splitlines()]
    assert rows and all(math.isfinite(rows[-1][k]) for k in ("critic_loss", "actor_loss", "alpha", "q_mean"))
    assert rows[-1]["updates"] > 0
    assert (tmp_path / algo / "policy.npz").exists() and (tmp_path / algo / "eval.json").exists()
    assert result.evaluation["tasks"] == 16 and len(result.evaluation["per_goal"]) == 8
    with np.load(tmp_path / algo / "policy.npz") as policy:
        meta = json.loads(str(policy["__meta__"]))
        assert meta["action_size"] == (2 if algo == "sac" else 3)


def test_resume_is_bit_exact(tmp_path):
    config_short = Config(algo="moseac", total_steps=8 * (8 + 40), **TINY)  # warmup 8 + 2 chunks
    config_long = Config(algo="moseac", total_steps=8 * (8 + 80), **TINY)  # warmup 8 + 4 chunks
    straight = train(config_long, run_dir=tmp_path / "straight", progress=False, tensorboard=False)
    train(config_short, run_dir=tmp_path / "resumed", progress=False, tensorboard=False)
    resumed = train(config_long, run_dir=tmp_path / "resumed", resume=True, progress=False, tensorboard=False)
    assert int(straight.state.iteration) == int(resumed.state.iteration) == 88
    leaves_a, leaves_b = jax.tree.leaves(straight.state), jax.tree.leaves(resumed.state)
    assert len(leaves_a) == len(leaves_b)
    for a, b in zip(leaves_a, leaves_b):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_second_signal_inside_a_chunk_leaves_the_last_checkpoint_and_the_resume_ends_bit_exact(
    tmp_path, monkeypatch, capsys
):
    """The chunk is donated the carry (the replay is updated in place), so a stop at once while it
    runs cannot save that carry: nothing is written over the last checkpoint, the run says so, and
    its resume ends as the run left alone does."""
    config = Config(algo="moseac", total_steps=8 * (8 + 80), **{**TINY, "checkpoint_every_chunks": 2})
    straight = train(config, run_dir=tmp_path / "straight", progress=False, tensorboard=False)
    monkeypatch.setattr(trainer_module, "run_chunks", loop_signalled_in_chunk(trainer_module.run_chunks, 3))
    stopped = train(config, run_dir=tmp_path / "resumed", progress=False, tensorboard=False)
    monkeypatch.undo()
    assert stopped.interrupted and stopped.state is None
    assert "the last checkpoint (iteration 48)" in capsys.readouterr().out  # chunk 2's; chunk 3 never ended
    assert checkpoint.latest_step(tmp_path / "resumed" / "checkpoints") == 48
    resumed = train(config, run_dir=tmp_path / "resumed", resume=True, progress=False, tensorboard=False)
    for a, b in zip(jax.tree.leaves(straight.state), jax.tree.leaves(resumed.state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_resumed_run_evaluates_at_the_same_iterations_as_the_run_left_alone(tmp_path, monkeypatch):
    """Evaluation cadence counts chunks from the run's start: a run stopped after an odd number of
    chunks and resumed logs the same rows (evaluations included) as the run left alone."""
    config = Config(algo="moseac", total_steps=8 * (8 + 120), **{**TINY, "eval_every_chunks": 2})  # 6 chunks
    train(config, run_dir=tmp_path / "straight", progress=False, tensorboard=False)
    # stopped at the end of chunk 3, as a signal would stop it, then resumed
    monkeypatch.setattr(trainer_module, "reached_target", lambda row, *_: row["iteration"] >= 68)
    train(config, run_dir=tmp_path / "resumed", progress=False, tensorboard=False, target_success=1.0)
    monkeypatch.undo()
    train(config, run_dir=tmp_path / "resumed", resume=True, progress=False, tensorboard=False)

    def rows(run):
        lines = (tmp_path / run / "metrics.jsonl").read_text().splitlines()
        clock = ("wall_seconds", "env_steps_per_second")
        return [{k: v for k, v in json.loads(line).items() if k not in clock} for line in lines]

    straight, resumed = rows("straight"), rows("resumed")
    evaluated = [r["iteration"] for r in straight if "eval_clean_success" in r]
    assert evaluated == [48, 88, 128]  # chunks 2, 4 and 6 after the 8 warm-up iterations
    assert [r["iteration"] for r in resumed if "eval_clean_success" in r] == evaluated
    assert resumed == straight


def test_checkpoint_of_another_config_is_refused(tmp_path):
    config = Config(algo="moseac", total_steps=8 * 28, **TINY)
    train(config, run_dir=tmp_path / "run", progress=False, tensorboard=False)
    other = Config(algo="moseac", total_steps=8 * 28, **{**TINY, "hidden_sizes": (16, 16)})
    with pytest.raises(checkpoint.CheckpointMismatch, match="hidden_sizes"):
        train(other, run_dir=tmp_path / "run", resume=True, progress=False, tensorboard=False)
    with pytest.raises(FileNotFoundError):
        train(config, run_dir=tmp_path / "missing", resume=True, progress=False, tensorboard=False)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_saves_the_run_like_ctrl_c(tmp_path, signum):
    """A run started in the background (SIGINT ignored by the shell, as `cmd &` does) and stopped
    by SIGTERM or SIGINT writes its checkpoint and policy and exits with 130."""
    run_dir = tmp_path / "run"
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items() if k != "hidden_sizes"]
    command = [
        sys.executable,
        "-m",
        "train",
        "train",
        "--algo",
        "sac",
        "--hidden-sizes",
        "32 32",
        "--steps",
        "100000000",
        "--run-dir",
        str(run_dir),
        *flags,
    ]
    process = subprocess.Popen(
        command,
        cwd=Path(__file__).parents[2],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        deadline = time.monotonic() + 240
        while not (run_dir / "metrics.jsonl").exists() or not (run_dir / "metrics.jsonl").read_text().strip():
            assert process.poll() is None and time.monotonic() < deadline, process.stdout.read().decode()[-2000:]
            time.sleep(0.5)
        process.send_signal(signum)
        output = process.communicate(timeout=240)[0].decode()
    finally:
        process.kill()
    assert process.returncode == 130, output[-2000:]
    assert "saving the last completed chunk" in output
    assert (run_dir / "policy.npz").exists() and checkpoint.latest_step(run_dir / "checkpoints") is not None


def test_a_stop_signal_during_a_checkpoint_save_lets_the_save_finish(tmp_path, monkeypatch):
    """The signal that broke CI: SIGTERM landing inside orbax's save. The save in progress must
    complete, the run stop at the next chunk boundary, and the final checkpoint hold that chunk."""
    saves, signalled = [], []
    real_save = checkpoint.save

    def save_while_signalled(directory, step, state, config, devices=1):
        if not signalled:
            signalled.append(step)
            os.kill(os.getpid(), signal.SIGTERM)  # handled at the next bytecode, i.e. inside this save
        real_save(directory, step, state, config, devices)
        saves.append(step)

    monkeypatch.setattr(checkpoint, "save", save_while_signalled)
    config = Config(algo="sac", total_steps=8 * 100_000, **TINY)
    result = train(config, run_dir=tmp_path / "run", progress=False, tensorboard=False)
    assert result.interrupted
    first_chunk = saves[0]
    assert saves == [first_chunk, first_chunk]  # the interrupted save finished; the final one saved the same chunk
    assert int(result.state.iteration) == first_chunk == checkpoint.latest_step(tmp_path / "run" / "checkpoints")
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the trainer's handler was removed again


@pytest.fixture
def sigint_as_at_a_terminal():
    """SIGINT handled as in a foreground Python process (a background job starts with it ignored)."""
    original = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, original)


def test_a_second_stop_signal_stops_at_once(sigint_as_at_a_terminal):
    with stop_on_signals() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.requested and stop.signal_name == "SIGINT"
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)  # the handler runs between bytecodes; this gives it one
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
