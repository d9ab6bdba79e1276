"""The learner's small pieces outside the compiled program, each against values written out by hand:
the device count a config resolves to (with JAX's device and process counts scripted), which parts
of the carry are split over the devices, the example row and the demonstration rows a learner
mixes in (zero row, file, planner call), and the host-side chunk summary. No compile: each test takes
well under a second."""

import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import PartitionSpec as P
from tiny_config import TINY

from envs.limo import LimoEnv
from vtsrl import demonstrations, learner
from vtsrl.config import Config
from vtsrl.learner import demonstration_rows, make_learner, resolve_devices, state_specs, summarize_chunk
from vtsrl.replay import Transition

SCALARS = ("reward", "task_reward", "duration", "terminal", "out_of_map", "on_line", "progress", "charge")


@pytest.fixture
def four_devices(monkeypatch):
    """JAX made to report 4 devices (of one host unless the test says otherwise)."""
    monkeypatch.setattr(jax, "device_count", lambda: 4)
    monkeypatch.setattr(jax, "process_count", lambda: 1)
    monkeypatch.setattr(jax, "devices", lambda: [SimpleNamespace(platform="cpu")] * 4)
    return monkeypatch


def test_devices_resolve_to_the_config_count_or_all(four_devices):
    """devices 0 is all 4, 2 and 4 are themselves; 8 is refused naming the range. Catches 0 not read
    as "all", the range check made inclusive, the message lost, and the multi-host rule applied on
    one host (`or`, `>= 1`)."""
    assert resolve_devices(Config(devices=0, num_envs=8, batch_size=32)) == 4
    assert resolve_devices(Config(devices=2, num_envs=8, batch_size=32)) == 2
    assert resolve_devices(Config(devices=4, num_envs=8, batch_size=32)) == 4
    with pytest.raises(ValueError, match=r"'devices' = 8 is out of range; allowed: 0 \(all\) or 1\.\.4 .*4 cpu"):
        resolve_devices(Config(devices=8, num_envs=8, batch_size=32))


def test_on_a_single_device_asking_for_two_is_refused_with_the_message(monkeypatch):
    """The laptop case: JAX sees one device, devices 2 is refused naming the range and the device's
    platform. Catches the message built from a device that is not there (an IndexError instead)."""
    monkeypatch.setattr(jax, "device_count", lambda: 1)
    monkeypatch.setattr(jax, "process_count", lambda: 1)
    monkeypatch.setattr(jax, "devices", lambda: [SimpleNamespace(platform="cpu")])
    with pytest.raises(ValueError, match=r"'devices' = 2 is out of range; allowed: 0 \(all\) or 1\.\.1 .*1 cpu"):
        resolve_devices(Config(devices=2, num_envs=8, batch_size=32))


def test_on_several_hosts_only_all_devices_are_allowed(four_devices):
    """Two processes: devices 2 is refused naming the hosts, 0 and 4 pass. Catches the host count
    compared with `> 2`, the device comparison inverted, the message lost."""
    four_devices.setattr(jax, "process_count", lambda: 2)
    assert resolve_devices(Config(devices=0, num_envs=8, batch_size=32)) == 4
    assert resolve_devices(Config(devices=4, num_envs=8, batch_size=32)) == 4
    with pytest.raises(ValueError, match=r"on several hosts \(2 processes\) allowed: 0 or 4"):
        resolve_devices(Config(devices=2, num_envs=8, batch_size=32))


@pytest.mark.parametrize("field,value", [("num_envs", 6), ("batch_size", 30)])
def test_a_count_that_does_not_divide_over_the_devices_is_refused_naming_it(four_devices, field, value):
    """Over all 4 devices num_envs 6 or batch_size 30 does not divide: refused, naming the field and
    its value. Catches the remainder replaced by a division (everything refused), the field names
    changed, the value left out of the message."""
    config = Config(devices=0, **{"num_envs": 8, "batch_size": 32, field: value})
    with pytest.raises(ValueError, match=rf"^config field '{field}' = {value} does not divide over 4 devices"):
        resolve_devices(config)


def test_on_one_device_a_config_resolves_to_one():
    assert resolve_devices(Config(devices=0, num_envs=3, batch_size=7)) == jax.device_count() == 1


def test_the_per_env_parts_of_the_carry_are_split_and_the_rest_replicated():
    """Replay rows, env states and episode trackers are split over the device axis; parameters,
    scheduler, demonstrations, key, counters and the replay's pointer and fill count are replicated.
    Catches any spec dropped, swapped or split along no axis."""
    specs = state_specs()
    split, same = P("devices"), P()
    assert learner.DEVICE_AXIS == "devices"
    assert (specs.replay.data, specs.env_state, specs.episodes) == (split, split, split)
    assert (specs.sac, specs.scheduler, specs.demos, specs.key, specs.iteration, specs.updates) == (same,) * 6
    assert (specs.replay.insert_at, specs.replay.size) == (same, same)


def test_without_demonstrations_the_learner_holds_one_zero_row_of_the_envs_shapes():
    """demo_fraction 0: one float32 zero row per field, obs and next_obs of the observation's size,
    action of the action's, the rest scalars; a demonstrations file named beside it is not read.
    Catches the file read or the planner run when demonstrations are off, the row count, shapes or
    dtype changed, any field left out."""
    env = SimpleNamespace(observation_size=5, action_size=3)
    rows = demonstration_rows(Config(demo_fraction=0.0, demonstrations="/nonexistent/demos.npz"), env)
    assert isinstance(rows, Transition)
    assert rows.obs.shape == rows.next_obs.shape == (1, 5) and rows.action.shape == (1, 3)
    for name in SCALARS:
        assert getattr(rows, name).shape == (1,), name
    for leaf in jax.tree.leaves(rows):
        assert leaf.dtype == np.float32 and not leaf.any()
    example = learner._example_row(env)
    assert example.obs.shape == example.next_obs.shape == (5,) and example.action.shape == (3,)
    assert all(jnp.shape(getattr(example, n)) == () for n in SCALARS)


def test_a_demonstrations_file_is_loaded_for_the_learners_env(tmp_path):
    """demo_fraction > 0 with a file: its rows (two hand-made ones here), checked to fit the env.
    Catches the file ignored (the planner run instead) and the env not passed to the check."""
    env = LimoEnv(dynamics="kinematic")
    rows = Transition(
        **{n: np.arange(2, dtype=np.float32) + i for i, n in enumerate(SCALARS)},
        obs=np.full((2, env.observation_size), 0.25, np.float32),
        action=np.full((2, env.action_size), -0.5, np.float32),
        next_obs=np.full((2, env.observation_size), 0.75, np.float32),
    )
    path = tmp_path / "demos.npz"
    demonstrations.save(path, rows, env)
    got = demonstration_rows(Config(demo_fraction=0.25, demonstrations=str(path), demo_tasks_per_goal=1), env)
    np.testing.assert_array_equal(got.obs, rows.obs)
    np.testing.assert_array_equal(got.charge, [7.0, 8.0])
    with pytest.raises(demonstrations.DemonstrationError, match="'action_size'"):
        demonstration_rows(
            Config(demo_fraction=0.25, demonstrations=str(path)), LimoEnv(dynamics="kinematic", fixed_duration=0.05)
        )


def test_without_a_file_the_planner_generates_the_rows_with_the_configs_seed_and_counts(monkeypatch):
    """demo_fraction > 0, no file: demonstrations.generate(env, seed_key(seed), demo_tasks_per_goal,
    demo_explore_share) (recorded here instead of run); its rows are returned, one row is enough,
    none is refused with its message. Catches the planner skipped, any argument dropped, misplaced
    or replaced, the seed's key not the config's, the empty check's count or comparison changed."""
    calls, answer = [], {}
    env = SimpleNamespace(observation_size=5, action_size=3)

    def generate(*args):
        calls.append(args)
        return answer["rows"]

    monkeypatch.setattr(demonstrations, "generate", generate)
    config = Config(demo_fraction=0.5, demonstrations="", seed=7, demo_tasks_per_goal=3, demo_explore_share=0.25)
    one = jax.tree.map(lambda x: np.ones((1,) + np.shape(x), np.float32), learner._example_row(env))
    answer["rows"] = one
    assert demonstration_rows(config, env) is one
    ((got_env, key, tasks, share),) = calls
    assert got_env is env and (tasks, share) == (3, 0.25)
    np.testing.assert_array_equal(np.asarray(key), np.asarray(demonstrations.seed_key(7)))
    assert not np.array_equal(np.asarray(key), np.asarray(demonstrations.seed_key(8)))
    answer["rows"] = jax.tree.map(lambda x: x[:0], one)
    with pytest.raises(
        ValueError, match="^the planner finished no demonstration cleanly in this env; set demo_fraction to 0$"
    ):
        demonstration_rows(config, env)


CHUNK = {
    "episodes": 4.0,
    "successes": 3.0,
    "clean_successes": 2.0,
    "episode_task_return": 100.0,
    "episode_steps": 60.0,
    "episode_time": 9.0,
    "out_of_map": 1.0,
    "line_steps": 5.0,
    "task_reward": 40.0,
    "shaped_reward": -20.0,
    "duration": 16.0,
    "iterations": 10.0,
    "critic_loss": 1.5,
    "actor_loss": -2.5,
    "alpha_loss": 0.25,
    "q_mean": 7.0,
    "entropy": -1.0,
    "alpha": 0.1,
}


def test_the_chunk_summary_divides_episode_sums_by_episodes_and_step_sums_by_env_steps():
    """4 episodes over 10 iterations of 8 envs (80 env steps): every entry by hand; with one episode
    the per-episode figures are the sums; with none they are NaN while the per-step ones stay.
    Catches any entry renamed or read from the wrong sum, a multiplication for a division, the
    episode count's floor made 2, and the NaN rule dropped or always taken."""
    got = summarize_chunk(CHUNK, num_envs=8)
    expected = {
        "episodes": 4.0,
        "train_clean_success": 0.5,
        "train_success": 0.75,
        "train_return": 25.0,
        "train_episode_steps": 15.0,
        "mean_duration": 0.2,
        "mean_task_reward": 0.5,
        "mean_shaped_reward": -0.25,
        "line_step_fraction": 5 / 80,
        "critic_loss": 1.5,
        "actor_loss": -2.5,
        "alpha_loss": 0.25,
        "q_mean": 7.0,
        "entropy": -1.0,
        "alpha": 0.1,
    }
    assert list(got) == list(expected)
    for key, value in expected.items():
        assert got[key] == pytest.approx(value), key
    one = summarize_chunk({**CHUNK, "episodes": 1.0, "successes": 1.0, "clean_successes": 0.0}, num_envs=8)
    assert (one["train_success"], one["train_clean_success"], one["train_return"], one["train_episode_steps"]) == (
        1.0,
        0.0,
        100.0,
        60.0,
    )
    none = summarize_chunk({**CHUNK, "episodes": 0.0}, num_envs=8)
    assert all(
        math.isnan(none[k]) for k in ("train_clean_success", "train_success", "train_return", "train_episode_steps")
    )
    assert none["mean_duration"] == pytest.approx(0.2) and none["episodes"] == 0.0


def test_warmup_and_total_iterations_cover_the_steps_in_whole_chunks():
    """8 envs, random_steps 20 and batch 32: warmup max(ceil(20/8), ceil(32/8)) = 4 iterations; 296
    total steps are 37 iterations, 33 after warmup, in 4 chunks of 10: 44 in all; 8 steps need no
    chunk after warmup. A 3-action env for SAC (2 actions) is refused. Catches the warmup's terms
    or rounding changed, the chunk count's rounding, and the action-size check dropped."""
    tiny = dict(TINY, random_steps=20, chunk_iterations=10, hidden_sizes=(8,))
    built = make_learner(Config(algo="moseac", total_steps=296, **tiny))
    assert (built.warmup_iterations, built.total_iterations, built.devices, built.mesh) == (4, 44, 1, None)
    assert make_learner(Config(algo="moseac", total_steps=8, **tiny)).total_iterations == 4
    assert make_learner(Config(algo="moseac", total_steps=8, **{**tiny, "random_steps": 50})).warmup_iterations == 7
    assert make_learner(Config(algo="moseac", total_steps=8 * 15, **tiny)).total_iterations == 24  # 11 left: 2 chunks
    with pytest.raises(ValueError, match=r"^env takes 3 action dims, algo 'sac' needs 2$"):
        make_learner(Config(algo="sac", total_steps=8, **tiny), LimoEnv(dynamics="kinematic"))
