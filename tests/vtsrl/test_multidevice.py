"""Many devices: the learner split over 2 virtual host devices.

JAX fixes the device count when it starts, so the 2-device run is a subprocess (this file run as a
script) started with XLA_FLAGS=--xla_force_host_platform_device_count=2. It trains through the
trainer with devices = 0 (all, here 2) and, beside it, devices = 1; this process (one device)
trains the plain program meanwhile. The checks: parameters and the other replicated state the same
on both devices, finite metrics, every env's steps in the replay, the warmup identical to one
device's, the sharded checkpoint restored exactly, devices = 1 bit-identical to the plain run, and each
device drawing its own randomness (two devices given the same envs and rows still step apart,
which catches the per-device key left unfolded: on one device that changes nothing).
"""

import dataclasses
import json
import math
import os
import subprocess
import sys
from functools import partial
from pathlib import Path

import jax
import numpy as np
import pytest
from tiny_config import TINY

from vtsrl import checkpoint
from vtsrl.config import Config, HParams
from vtsrl.learner import DEVICE_AXIS, make_learner, resolve_devices

ROOT = Path(__file__).resolve().parents[2]
NUM_DEVICES = 2
# warmup 8 iterations (random_steps / num_envs) + 2 chunks of 5
# LayerNorm off: XLA's CPU reductions in it round differently in a process that splits the host
# into 2 devices, so the devices = 1 run could not be compared with the plain one bit for bit.
CONFIG = dict(
    TINY,
    algo="moseac",
    num_envs=4,
    buffer_capacity=256,
    random_steps=32,
    chunk_iterations=5,
    max_episode_steps=20,
    eval_tasks=4,
    eval_every_chunks=10,
    checkpoint_every_chunks=10,
    total_steps=4 * 18,
    demo_fraction=0.5,  # demonstrations in the batches, as a default run has them
    demo_tasks_per_goal=2,
    critic_layer_norm=False,
)
WARMUP, ITERATIONS = 8, 18


def _direct_run(config: Config):
    """init, warmup and the chunks, jitted as the trainer does, without the host loop."""
    learner = make_learner(config)
    hp = HParams.from_config(config)
    state = jax.jit(learner.init)(jax.random.PRNGKey(config.seed), hp)
    state, _ = jax.jit(partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))(state, hp)
    chunk = jax.jit(partial(learner.run_chunk, learn=True))
    while int(state.iteration) < learner.total_iterations:
        state, _ = chunk(state, hp)
    return state


def _shards_identical(tree) -> bool:
    """Every leaf holds one copy per device, all equal bit for bit."""
    for leaf in jax.tree.leaves(tree):
        shards = [np.asarray(s.data) for s in leaf.addressable_shards]
        if len(shards) != NUM_DEVICES or not all(np.array_equal(shards[0], s) for s in shards[1:]):
            return False
    return True


def child(out: Path) -> None:
    """Runs in the 2-device process; writes report.json and one_device.npz for the parent's asserts."""
    from vtsrl.trainer import train

    assert jax.device_count() == NUM_DEVICES, jax.devices()
    config = Config(**CONFIG)  # devices = 0: all of them
    result = train(config, run_dir=out / "run", progress=False, tensorboard=False)
    state = result.state
    rows = [json.loads(line) for line in (out / "run" / "metrics.jsonl").read_text().splitlines()]
    replay = state.replay.data
    # duration >= d_min > 0 in every written row: the rows filled, shard by shard
    filled = [int(np.sum(np.asarray(s.data) > 0)) for s in replay.duration.addressable_shards]
    report = {
        "devices": len(state.env_state.obs.sharding.device_set),
        "env_sharding": list(state.env_state.obs.sharding.spec),
        "replay_sharding": list(replay.obs.sharding.spec),
        "identical": {
            name: _shards_identical(tree)
            for name, tree in (
                ("actor", state.sac.actor_params),
                ("critic", state.sac.critic_params),
                ("target_critic", state.sac.target_critic_params),
                ("log_alpha", state.sac.log_alpha),
                ("optimizers", (state.sac.actor_opt, state.sac.critic_opt, state.sac.alpha_opt)),
                ("scheduler", state.scheduler),
                ("counters", (state.key, state.iteration, state.updates)),
            )
        },
        "iteration": int(state.iteration),
        "updates": int(state.updates),
        "filled_rows_per_device": filled,
        "rows": rows,
        "eval_tasks": result.evaluation["tasks"],
    }
    # the saved carry restores exactly, with its sharding; another device count is refused
    restored, _ = checkpoint.restore(out / "run" / "checkpoints", state, config, devices=NUM_DEVICES)
    report["restored_equal"] = all(
        np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(restored))
    )
    report["restored_sharding"] = all(
        a.sharding == b.sharding for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(restored))
    )
    try:
        checkpoint.check_compatible(out / "run" / "checkpoints", config, devices=1)
        report["other_count_refused"] = ""
    except checkpoint.CheckpointMismatch as error:
        report["other_count_refused"] = str(error)

    # Each device draws its own randomness (its key folded with its index): with device 1's envs and
    # replay rows made copies of device 0's, one learning iteration still acts and samples apart.
    def mirrored(leaf):
        if not (
            isinstance(leaf.sharding, jax.sharding.NamedSharding) and tuple(leaf.sharding.spec)[:1] == (DEVICE_AXIS,)
        ):
            return leaf
        x = np.array(leaf)
        half = x.shape[0] // NUM_DEVICES
        x[half:] = x[:half]
        return jax.device_put(x, leaf.sharding)

    twin = jax.tree.map(mirrored, state)
    report["mirrored_equal"] = bool(np.array_equal(*np.split(np.asarray(twin.env_state.obs), NUM_DEVICES)))
    # run_chunk called without `learn`, as a user would: it learns by default on many devices too
    learner = make_learner(config)
    stepped = jax.jit(partial(learner.run_chunk, iterations=1))(twin, HParams.from_config(config))[0]
    # the learner names the mesh its state lives on, for a user placing arrays beside it
    report["learner_mesh"] = [list(learner.mesh.axis_names), learner.mesh.devices.size]
    report["state_on_learner_mesh"] = state.env_state.obs.sharding.mesh == learner.mesh
    halves = np.split(np.asarray(stepped.env_state.obs), NUM_DEVICES)
    report["devices_draw_apart"] = not np.array_equal(halves[0], halves[1])
    report["default_chunk_updates"] = int(stepped.updates) - int(twin.updates)
    one = _direct_run(dataclasses.replace(config, devices=1))
    np.savez(out / "one_device.npz", *[np.asarray(x) for x in jax.tree.leaves(one)])
    # the replay of the 2-device run in one device's row order (iteration-major, envs in order)
    per_device = config.num_envs // NUM_DEVICES
    np.savez(
        out / "two_device_replay.npz",
        **{
            name: np.concatenate(
                [
                    np.asarray(s.data).reshape((-1, per_device) + s.data.shape[1:])
                    for s in getattr(replay, name).addressable_shards
                ],
                axis=1,
            ).reshape((-1,) + getattr(replay, name).shape[1:])
            for name in ("obs", "action", "reward", "task_reward", "duration", "next_obs", "terminal", "on_line")
        },
    )
    (out / "report.json").write_text(json.dumps(report))


@pytest.mark.slow
def test_two_devices_match_and_devices_1_is_the_plain_program(tmp_path):
    env = dict(os.environ)
    # XLA's CPU collectives abort when one device reaches a rendezvous over 40 s (the default)
    # after another: on a loaded machine a starved device thread can, so the limit is raised.
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={NUM_DEVICES}"
        " --xla_cpu_collective_call_terminate_timeout_seconds=900"
    ).strip()
    # the repository and the tests' folder (tiny_config), as pytest's conftest gives this process
    paths = [str(ROOT), str(ROOT / "tests")] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    env["PYTHONPATH"] = os.pathsep.join(paths)
    proc = subprocess.Popen(
        [sys.executable, __file__, str(tmp_path)],
        env=env,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        plain = _direct_run(Config(**CONFIG, devices=1))  # in this one-device process, meanwhile
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr[-4000:]
    report = json.loads((tmp_path / "report.json").read_text())

    assert report["devices"] == NUM_DEVICES
    assert report["env_sharding"] == report["replay_sharding"] == ["devices"]  # split over envs / rows
    assert all(report["identical"].values()), report["identical"]
    # every env of both devices stepped every iteration, and each step reached its device's replay
    assert (
        report["iteration"] == ITERATIONS
        and report["updates"] == (ITERATIONS - WARMUP) * CONFIG["updates_per_iteration"]
    )
    assert report["filled_rows_per_device"] == [ITERATIONS * CONFIG["num_envs"] // NUM_DEVICES] * NUM_DEVICES
    last = report["rows"][-1]
    assert last["env_steps"] == ITERATIONS * CONFIG["num_envs"] and report["eval_tasks"] == CONFIG["eval_tasks"]
    for row in report["rows"]:
        assert all(
            math.isfinite(row[k])
            for k in (
                "critic_loss",
                "actor_loss",
                "alpha_loss",
                "alpha",
                "q_mean",
                "entropy",
                "mean_task_reward",
                "alpha_m",
            )
        ), row
    assert report["restored_equal"] and report["restored_sharding"]
    assert "split over 2 device(s), this run has 1" in report["other_count_refused"]
    assert report["mirrored_equal"] and report["devices_draw_apart"]
    assert report["default_chunk_updates"] == CONFIG["updates_per_iteration"]
    assert report["learner_mesh"] == [[DEVICE_AXIS], NUM_DEVICES] and report["state_on_learner_mesh"]

    # devices = 1 in the 2-device process is the plain program: bit-identical carry
    with np.load(tmp_path / "one_device.npz") as one:
        leaves = jax.tree.leaves(plain)
        assert len(one.files) == len(leaves)
        for i, leaf in enumerate(leaves):
            np.testing.assert_array_equal(one[f"arr_{i}"], np.asarray(leaf))
    # warmup (uniform actions drawn for all envs) is the same on 2 devices as on one, row for row,
    # to float32 rounding: the sharded program is compiled differently (fusions, operation order)
    rows = WARMUP * CONFIG["num_envs"]
    with np.load(tmp_path / "two_device_replay.npz") as two:
        for name in two.files:
            np.testing.assert_allclose(
                two[name][:rows],
                np.asarray(getattr(plain.replay.data, name))[:rows],
                rtol=1e-5,
                atol=1e-6,
                err_msg=name,
            )
        # A chunk's logged means are over both devices' envs: its mean duration, task reward and
        # line-step fraction are those of the replay rows it wrote (catches the chunk's sums not
        # added over devices, which logs one device's sum as if it were all envs').
        span = CONFIG["chunk_iterations"] * CONFIG["num_envs"]
        assert [row["env_steps"] for row in report["rows"]] == list(
            range(rows + span, ITERATIONS * CONFIG["num_envs"] + 1, span)
        )
        for row in report["rows"]:
            written = slice(row["env_steps"] - span, row["env_steps"])
            for logged, stored in (
                ("mean_duration", "duration"),
                ("mean_task_reward", "task_reward"),
                ("line_step_fraction", "on_line"),
            ):
                np.testing.assert_allclose(
                    row[logged], np.mean(two[stored][written]), rtol=1e-5, atol=1e-6, err_msg=logged
                )


def test_device_count_is_validated():
    with pytest.raises(ValueError, match="'devices'"):
        Config(devices=-1)
    with pytest.raises(ValueError, match="'num_envs'.*multiple of devices = 4"):
        Config(num_envs=6, devices=4)
    with pytest.raises(ValueError, match="'batch_size'.*multiple of devices = 4"):
        Config(num_envs=8, batch_size=30, devices=4)
    too_many = jax.device_count() + 1
    with pytest.raises(ValueError, match=rf"'devices' = {too_many} is out of range"):
        resolve_devices(Config(num_envs=too_many, batch_size=too_many, devices=too_many))
    assert resolve_devices(Config(devices=0)) == jax.device_count()


def test_devices_leaves_the_static_hash_and_old_manifests_alone(tmp_path):
    """Checkpoints written before Config.devices existed still resume on one device."""
    assert Config(devices=2).static_hash() == Config(devices=0).static_hash() == Config().static_hash()
    config = Config()
    manifest = {"version": checkpoint.__version__, "static_hash": config.static_hash(), "config": config.to_dict()}
    (tmp_path / checkpoint.MANIFEST).write_text(json.dumps(manifest))  # no "devices" key: one device
    checkpoint.check_compatible(tmp_path, config, devices=1)
    with pytest.raises(checkpoint.CheckpointMismatch, match="resume with devices = 1"):
        checkpoint.check_compatible(tmp_path, config, devices=2)


def test_cli_initializes_jax_distributed_before_training(tmp_path, monkeypatch):
    """`python -m train train --coordinator ... --num-processes ... --process-id ...` on each host."""
    from types import SimpleNamespace

    import vtsrl.trainer
    from train.cli import main

    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kw: calls.append(("initialize", kw)))
    monkeypatch.setattr(
        vtsrl.trainer,
        "train",
        lambda config, **kw: (
            calls.append(("train", config.devices))
            or SimpleNamespace(evaluation=None, run_dir=kw["run_dir"], wall_seconds=0.0, interrupted=False)
        ),
    )
    argv = ["train", "--coordinator", "host0:1234", "--num-processes", "2", "--process-id", "1"]
    assert main(argv + ["--run-dir", str(tmp_path)]) == 0
    assert calls == [
        ("initialize", {"coordinator_address": "host0:1234", "num_processes": 2, "process_id": 1}),
        ("train", 0),
    ]
    assert main(argv) == 2  # no shared --run-dir: refused
    calls.clear()
    assert main(["train", "--run-dir", str(tmp_path), "--devices", "1"]) == 0  # one host: not called
    assert calls == [("train", 1)]


if __name__ == "__main__":
    child(Path(sys.argv[1]))
