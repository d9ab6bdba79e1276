"""MOSEAC and SEAC learn the easy variant from scratch, as fixed-rate SAC does in test_learner.py:
a goal just outside the start pocket, round the corner, seeded, a few thousand updates."""

import dataclasses
from functools import partial

import jax
import pytest

from envs.limo import LimoEnv
from vtsrl.algorithms import env_config
from vtsrl.config import Config, HParams
from vtsrl.evaluation import make_evaluator, summarize_evaluation
from vtsrl.learner import make_learner

# Planner demonstrations (where Config has them) are off: the test is of the reward and the update.
NO_DEMOS = {"demo_fraction": 0.0} if "demo_fraction" in {f.name for f in dataclasses.fields(Config)} else {}


def _success_rate(summary: dict) -> float:
    """The headline success of a summary (clean success where the evaluation reports it)."""
    return summary["clean_success_rate"] if "clean_success_rate" in summary else summary["success_rate"]


@pytest.mark.parametrize("algo", ["moseac", "seac"])
def test_a_variable_rate_learner_solves_an_easy_variant(algo):
    """Untrained the policy fails (< 0.5); after 8 chunks of learning it solves >= 75 % of the
    tasks in one of the last three evaluations. Catches a reward that no longer pays for reaching
    the goal (its sign or its duration factor turned), and an update that does not learn (the
    critic target or the actor's gradient broken): either leaves the success near 0. The bar is
    not 90 %: XLA rounds differently on another CPU kind and SEAC's best of the three was 0.85 on
    one (AMD EPYC family 25 model 1) where it passed 0.9 on another (model 17)."""
    config = Config(
        algo=algo,
        dynamics="kinematic",
        num_envs=16,
        updates_per_iteration=2,
        hidden_sizes=(64, 64),
        batch_size=128,
        random_steps=1000,
        chunk_iterations=200,
        max_episode_steps=100,
        **NO_DEMOS,
    )
    env = LimoEnv(env_config(config, goals=((0.25, 0.0),)))
    learner = make_learner(config, env)
    hp = HParams.from_config(config)
    evaluate = jax.jit(make_evaluator(env, learner.sac.actor, 0, 20))
    state = jax.jit(learner.init)(jax.random.PRNGKey(0), hp)
    untrained = _success_rate(summarize_evaluation(evaluate(state.sac.actor_params), env.goals))
    state, _ = jax.jit(partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))(state, hp)
    chunk = jax.jit(partial(learner.run_chunk, learn=True))
    successes = []
    for i in range(8):
        state, _ = chunk(state, hp)
        if i >= 5:
            successes.append(_success_rate(summarize_evaluation(evaluate(state.sac.actor_params), env.goals)))
    assert untrained < 0.5
    assert max(successes) >= 0.75, successes
