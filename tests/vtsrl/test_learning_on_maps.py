"""The default learner (MOSEAC with its demonstrations, exploring starts, geodesic shaping and the
clean-task rules) on another map than the paper's: the hallway, one goal past the box that stands
across the start's lane, so the straight line is not the way (it runs into the box) and a clean
drive must take the hallway's own geometry round it. Clean success from none to >= 0.9 in three
evaluations within fourteen chunks (keeping the default's clearance from the lines, the box's passage
is narrower in training: seed 0 is clean from the ninth chunk on)."""

from functools import partial

import jax
import pytest

from envs.limo import LimoEnv
from vtsrl.algorithms import env_config
from vtsrl.config import Config, HParams
from vtsrl.evaluation import make_evaluator, summarize_evaluation
from vtsrl.learner import make_learner


@pytest.mark.slow
def test_the_default_learner_drives_cleanly_round_the_hallways_box():
    config = Config(
        map="hallway",
        dynamics="kinematic",
        hidden_sizes=(64, 64),
        batch_size=128,
        updates_per_iteration=2,
        random_steps=1000,
        chunk_iterations=200,
        max_episode_steps=100,
        demo_tasks_per_goal=8,
    )
    env = LimoEnv(env_config(config, goals=((1.5, -0.7),)))
    learner = make_learner(config, env)
    hp = HParams.from_config(config)
    evaluate = jax.jit(make_evaluator(env, learner.sac.actor, 0, 20))
    state = jax.jit(learner.init)(jax.random.PRNGKey(0), hp)
    untrained = summarize_evaluation(evaluate(state.sac.actor_params), env.goals)["clean_success_rate"]
    state, _ = jax.jit(partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))(state, hp)
    chunk = jax.jit(partial(learner.run_chunk, learn=True))
    clean = []
    while len(clean) < 14 and sum(c >= 0.9 for c in clean) < 3:
        state, _ = chunk(state, hp)
        clean.append(summarize_evaluation(evaluate(state.sac.actor_params), env.goals)["clean_success_rate"])
    assert untrained < 0.5
    assert sum(c >= 0.9 for c in clean) >= 3, clean
