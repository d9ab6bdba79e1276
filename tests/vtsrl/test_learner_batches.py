"""What one update learns from: online and demonstration rows mixed, every row's reward computed
when the batch is drawn (with the scheduler of that moment), goals relabeled consistently; each
checked against a NumPy computation from the stored fields."""

import dataclasses
import hashlib
import json
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fixture_scope import module_except_in_mutation_stats
from tiny_config import TINY

from vtsrl import checkpoint
from vtsrl.config import PRESETS, Config, HParams, preset_config
from vtsrl.learner import make_learner

SMALL = dict(
    TINY,
    demo_fraction=0.5,
    demo_tasks_per_goal=2,
    hidden_sizes=(16, 16),
    batch_size=64,
    random_steps=160,
    chunk_iterations=10,
    k_update=50,
    distance="euclidean",
    geodesic_clearance=0.0,
    # The planner's paths keep no clearance here (the geodesic's is 0), so training's own clearance
    # would judge most of its drives unclean and leave few demonstrations to check the mixing with.
    line_clearance=0.0,
)


def _warm(config):
    learner = make_learner(config)
    hp = HParams.from_config(config)
    state = jax.jit(learner.init)(jax.random.PRNGKey(0), hp)
    state, _ = jax.jit(partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))(state, hp)
    return learner, hp, state


@pytest.fixture(scope=module_except_in_mutation_stats)
def moseac():
    return _warm(Config(algo="moseac", relabel_fraction=0.0, **SMALL))


def _np(tree):
    return jax.tree.map(np.asarray, tree)


def _rows_in(rows, table):
    """Bool per row of `rows`: is its (obs, action, next_obs) a row of `table`?"""
    key = lambda t: np.concatenate([t.obs, t.action, t.next_obs], axis=1).round(6)
    have = {r.tobytes() for r in key(table)}
    return np.array([r.tobytes() in have for r in key(rows)])


def test_half_of_each_batch_comes_from_the_demonstrations(moseac):
    """Catches demo rows not mixed in, mixed at the wrong share, or drawn from the online buffer."""
    learner, hp, state = moseac
    batch = _np(jax.jit(learner.draw_batch)(state, jax.random.PRNGKey(5), hp))
    demos = _np(state.demos)
    online = jax.tree.map(lambda x: x[: int(state.replay.size)], _np(state.replay.data))
    half = learner.config.batch_size // 2
    assert _rows_in(jax.tree.map(lambda x: x[half:], batch), demos).all()
    assert _rows_in(jax.tree.map(lambda x: x[:half], batch), online).all()
    assert not _rows_in(
        jax.tree.map(lambda x: x[:half], batch), demos
    ).any()  # random warmup never drives the planner's path
    assert (demos.terminal > 0).sum() >= 12  # most of the 2 drives per goal clean, one terminal row each


def test_reward_is_computed_when_drawn_with_the_current_scheduler(moseac):
    """MOSEAC: R = alpha_m R_t D_min/D - alpha_eps + shaping * progress (the goal's R_t without
    D_min/D, goal_reward="unscaled"), with the alpha_m and
    alpha_eps of the moment the batch is drawn (not those at collection); catches a reward frozen at
    collection time, a dropped progress term or a wrong duration factor."""
    learner, hp, state = moseac
    scheduler = state.scheduler.replace(alpha_m=jnp.float32(2.5), alpha_eps=jnp.float32(0.07))
    batch = _np(jax.jit(learner.draw_batch)(state.replace(scheduler=scheduler), jax.random.PRNGKey(6), hp))
    c = learner.config
    goal = (batch.terminal > 0) & (batch.charge == 0)  # the default pays alpha_m * 500 without D_min/D
    duration_factor = np.where(goal, 1.0, c.d_min / batch.duration)
    expected = 2.5 * batch.task_reward * duration_factor - 0.07 + c.progress_shaping * batch.progress
    assert goal.any()
    np.testing.assert_allclose(batch.reward, expected, rtol=1e-5, atol=1e-4)
    assert np.abs(batch.progress).max() > 0.01 and (batch.task_reward != 0).any()  # both terms have teeth


def test_seac_reward_and_the_collected_reward_of_the_replay():
    """SEAC: R = 3 R_t - 0.1 - 0.11 D + shaping * progress, for drawn rows and for the reward the
    replay stored at collection (what the training logs sum): catches the collected reward losing
    its progress shaping."""
    learner, hp, state = _warm(Config(**dict(SMALL, algo="seac", relabel_fraction=0.0, demo_fraction=0.0)))
    rows = jax.tree.map(lambda x: x[: int(state.replay.size)], _np(state.replay.data))
    expected = 3.0 * rows.task_reward - 0.1 - 0.11 * rows.duration + 50.0 * rows.progress
    np.testing.assert_allclose(rows.reward, expected, rtol=1e-5, atol=1e-4)
    assert np.abs(rows.progress).max() > 0.01
    batch = _np(jax.jit(learner.draw_batch)(state, jax.random.PRNGKey(7), hp))
    np.testing.assert_allclose(
        batch.reward,
        3.0 * batch.task_reward - 0.1 - 0.11 * batch.duration + 50.0 * batch.progress,
        rtol=1e-5,
        atol=1e-4,
    )


def _goal_indices(obs, goals):
    """Each row's goal (obs[:, 2:4], scaled by 1.5) as an index into `goals`, checked to be one."""
    goal = obs[:, 2:4] * 1.5
    index = np.argmin(np.linalg.norm(goal[:, None] - goals[None], axis=2), axis=1)
    np.testing.assert_allclose(goal, goals[index], atol=1e-5)
    return index


def _goals_before_relabeling(batch, state, goals):
    """The goal each batch row had where it is stored (replay or demonstrations): the row found by
    every field that relabeling leaves alone (obs and next_obs without their goal, the action)."""
    stored = jax.tree.map(
        lambda a, b: np.concatenate([a, b]),
        jax.tree.map(lambda x: x[: int(state.replay.size)], _np(state.replay.data)),
        _np(state.demos),
    )
    key = lambda t: np.concatenate(
        [np.delete(t.obs, [2, 3], axis=1), np.delete(t.next_obs, [2, 3], axis=1), t.action], axis=1
    ).round(5)
    where = {row.tobytes(): i for i, row in enumerate(key(stored))}
    found = [where.get(row.tobytes()) for row in key(batch)]
    assert None not in found, "a batch row is in neither the replay nor the demonstrations"
    return _goal_indices(stored.obs[np.asarray(found)], goals)


def test_relabeled_rows_carry_the_new_goal_and_its_reward():
    """relabel_fraction 1: every row (online and demonstration) gets a goal of the map, drawn from
    all of them, written into obs and next_obs, and R_t, progress, terminal and the learner's reward
    recomputed for it (Euclidean distance here, so NumPy recomputes them); catches relabeling
    skipped (the rows keep the goals they were stored with), a goal never drawn, a relabeled row
    that keeps the old goal in obs or stores the raw R_t as its reward."""
    learner, hp, state = _warm(Config(algo="moseac", relabel_fraction=1.0, **SMALL))
    env, c = learner.env, learner.config
    goals = env.goals.astype(np.float64)
    draw = jax.jit(learner.draw_batch)
    # a batch with a row that reaches its new goal, so that the goal's branch is checked too (a
    # random goal is reached by about one row in a few hundred)
    for key in range(8, 40):
        batch = _np(draw(state, jax.random.PRNGKey(key), hp))
        index = _goal_indices(batch.obs, goals)
        if (np.linalg.norm(batch.next_obs[:, 0:2] * 1.5 - goals[index], axis=1) <= 0.2).any():
            break
    before = _goals_before_relabeling(batch, state, goals)
    # a new goal drawn uniformly is the stored one for about 1 row in num_goals
    assert np.mean(index != before) > 0.5 and set(index.tolist()) == set(range(env.num_goals))
    np.testing.assert_array_equal(batch.next_obs[:, 2:4], batch.obs[:, 2:4])
    p0, p1 = batch.obs[:, 0:2] * 1.5, batch.next_obs[:, 0:2] * 1.5
    progress = np.linalg.norm(p0 - goals[index], axis=1) - np.linalg.norm(p1 - goals[index], axis=1)
    reached = np.linalg.norm(p1 - goals[index], axis=1) <= 0.2
    line, out = batch.on_line > 0, batch.out_of_map > 0
    task_reward = np.where(out, -100.0, np.where(line, -30.0, np.where(reached, 500.0, 0.0)))
    np.testing.assert_allclose(batch.progress, progress, atol=1e-4)
    np.testing.assert_allclose(batch.task_reward, task_reward)
    np.testing.assert_array_equal(batch.terminal, (out | line | reached).astype(np.float32))
    factor = np.where(reached & ~line & ~out, 1.0, c.d_min / batch.duration)  # the goal's +500 unscaled
    expected = task_reward * factor - 0.1 + 50.0 * progress  # alpha_m 1, alpha_eps 0.1 at start
    np.testing.assert_allclose(batch.reward, expected, rtol=1e-4, atol=1e-3)
    assert reached.any()


def test_half_relabeled_the_rows_not_picked_keep_their_goal():
    """relabel_fraction 0.5: about half the rows get a new goal; the others keep the goal they were
    stored with, in obs and next_obs alike, and every goal is one of the map's. Catches the rows not
    picked given a corrupted goal, or every row relabeled or none."""
    learner, hp, state = _warm(Config(algo="moseac", relabel_fraction=0.5, **SMALL))
    batch = _np(jax.jit(learner.draw_batch)(state, jax.random.PRNGKey(8), hp))
    goals = learner.env.goals.astype(np.float64)
    index = _goal_indices(batch.obs, goals)
    before = _goals_before_relabeling(batch, state, goals)
    np.testing.assert_array_equal(batch.next_obs[:, 2:4], batch.obs[:, 2:4])
    # half picked, and of those 7 in 8 given another of the 8 goals: about 0.44 of the rows change
    assert 0.2 < np.mean(index != before) < 0.7


def test_relabeled_rows_on_many_maps_keep_to_their_own_map():
    """With many maps a row's new goal must be one of its own map's goals (the walls and lines its
    positions were driven among): the row's map is found from its stored goal, the new goal drawn
    within that map. Catches the search for the stored goal computed wrongly (a row given another
    map's goal) and the draw made over every map's goals."""
    config = Config(**dict(SMALL, algo="moseac", relabel_fraction=1.0, demo_fraction=0.0, maps=("paper", "hallway")))
    learner, hp, state = _warm(config)
    batch = _np(jax.jit(learner.draw_batch)(state, jax.random.PRNGKey(8), hp))
    goals, maps = learner.env.goals.astype(np.float64), learner.env.goal_maps
    index = _goal_indices(batch.obs, goals)
    before = _goals_before_relabeling(batch, state, goals)
    assert set(maps[before].tolist()) == {0, 1} and (index != before).any()  # the check below has teeth
    np.testing.assert_array_equal(maps[index], maps[before])
    np.testing.assert_array_equal(batch.next_obs[:, 2:4], batch.obs[:, 2:4])


def test_the_previous_default_is_a_preset_and_its_checkpoints_are_refused(tmp_path):
    """--preset shortcut is the default before clean success (lines charged, the episode goes on,
    no demonstrations); a checkpoint written by that default, whose config lacks the new fields, is
    refused on resume by the config hash, naming the fields that differ."""
    old = preset_config("shortcut")
    assert (old.line_crossing, old.line_check, old.demo_fraction, old.critic_layer_norm) == (
        "continue",
        "chord",
        0.0,
        False,
    )
    assert preset_config("paper").line_crossing == "continue" and "shortcut" in PRESETS
    new_fields = {
        "line_check",
        "demo_fraction",
        "demo_tasks_per_goal",
        "demo_explore_share",
        "demonstrations",
        "critic_layer_norm",
        "discount",
    }
    written = {k: v for k, v in old.to_dict().items() if k not in new_fields}
    ignored = {"total_steps", "eval_every_chunks", "checkpoint_every_chunks", "devices"}
    payload = {k: v for k, v in written.items() if k not in ignored and not (k == "actor_critics" and v == "updated")}
    old_hash = hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]
    (tmp_path / checkpoint.MANIFEST).write_text(
        json.dumps(
            {"version": checkpoint.__version__, "static_hash": old_hash, "config": written, "step": 1, "devices": 1}
        )
    )
    with pytest.raises(checkpoint.CheckpointMismatch, match="critic_layer_norm"):
        checkpoint.check_compatible(tmp_path, Config())
    with pytest.raises(checkpoint.CheckpointMismatch, match="fields that differ"):
        checkpoint.check_compatible(tmp_path, old)


def test_demonstration_settings_are_checked():
    with pytest.raises(ValueError, match="demo_fraction"):
        Config(demo_fraction=1.0)
    with pytest.raises(ValueError, match="discount"):
        Config(discount="per_minute")
    with pytest.raises(ValueError, match="line_check"):
        Config(line_check="arc")


def test_per_second_discount_is_gamma_to_the_duration():
    """discount='per_second': the bootstrap weight of a row is gamma ** D (NumPy), not gamma."""
    from vtsrl.networks import sample_action
    from vtsrl.replay import Transition
    from vtsrl.sac import critic_loss, init_sac, make_sac

    config = Config(algo="moseac", hidden_sizes=(8,), discount="per_second", gamma=0.8)
    sac, hp = make_sac(config), HParams.from_config(config)
    state = init_sac(sac, jax.random.PRNGKey(1), 49, 3, hp)
    rows = 4
    k = jax.random.split(jax.random.PRNGKey(2), 3)
    duration = jnp.asarray([0.02, 0.1, 0.3, 0.5])
    batch = Transition(
        obs=jax.random.normal(k[0], (rows, 49)),
        action=jax.random.uniform(k[1], (rows, 3), minval=-1),
        reward=jnp.ones(rows),
        task_reward=jnp.zeros(rows),
        duration=duration,
        next_obs=jax.random.normal(k[2], (rows, 49)),
        terminal=jnp.zeros(rows),
        out_of_map=jnp.zeros(rows),
        on_line=jnp.zeros(rows),
        progress=jnp.zeros(rows),
        charge=jnp.zeros(rows),
    )
    key = jax.random.PRNGKey(3)
    loss, _ = critic_loss(state.critic_params, sac, state, batch, key, hp.gamma)
    mean, log_std = sac.actor.apply(state.actor_params, batch.next_obs)
    a, logp = sample_action(key, mean, log_std)
    soft = np.asarray(
        jnp.min(sac.critic.apply(state.target_critic_params, batch.next_obs, a), -1) - jnp.exp(state.log_alpha) * logp,
        np.float64,
    )
    target = 1.0 + 0.8 ** np.asarray(duration, np.float64) * soft
    q = np.asarray(sac.critic.apply(state.critic_params, batch.obs, batch.action), np.float64)
    assert float(loss) == pytest.approx(0.5 * np.mean(np.sum((q - target[:, None]) ** 2, axis=1)), rel=1e-4)
    per_step = dataclasses.replace(config, discount="per_step")
    loss_step, _ = critic_loss(state.critic_params, make_sac(per_step), state, batch, key, hp.gamma)
    assert abs(float(loss_step) - float(loss)) > 1e-6


@pytest.mark.parametrize("goal_reward", ["scaled", "unscaled"])
def test_moseac_goal_reward_with_and_without_the_duration_factor(goal_reward):
    """A goal step (terminal, no charge) pays alpha_m * 500 * D_min / D under "scaled" (the paper's)
    and alpha_m * 500 whatever D under "unscaled"; a line step's -30 and a plain step are scaled
    either way. Hand-computed: catches the goal reward left scaled, or a charge taken for a goal."""
    from vtsrl.algorithms import learner_reward
    from vtsrl.scheduler import init_scheduler

    config = Config(algo="moseac", goal_reward=goal_reward, progress_shaping=0.0)
    scheduler = init_scheduler(4, config.k_update, jnp.float32(1.0)).replace(
        alpha_m=jnp.float32(2.0), alpha_eps=jnp.float32(0.05)
    )
    task_reward = jnp.asarray([500.0, 500.0, -30.0, 0.0])
    charge = jnp.asarray([0.0, 0.0, -30.0, 0.0])
    terminal = jnp.asarray([1.0, 1.0, 1.0, 0.0])
    duration = jnp.asarray([0.02, 0.5, 0.5, 0.1])
    got = np.asarray(
        learner_reward(
            config, task_reward, jnp.zeros(4), charge, duration, scheduler, HParams.from_config(config), terminal
        )
    )
    goal = [1000.0, 1000.0] if goal_reward == "unscaled" else [1000.0, 1000.0 * 0.02 / 0.5]
    np.testing.assert_allclose(got, np.array(goal + [2.0 * -30.0 * 0.02 / 0.5, 0.0]) - 0.05, rtol=1e-6)
    with pytest.raises(ValueError, match="goal_reward"):
        Config(goal_reward="flat")
