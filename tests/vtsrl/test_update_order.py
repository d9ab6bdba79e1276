"""Two rules checked without reusing the code under test: which critics the actor's step is taken
against (by what the actor's step depends on, not by recomputing it with the module's own loss),
and that a field added later keeps the config hash earlier runs recorded (a literal hash)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fixture_scope import module_except_in_mutation_stats

from vtsrl.config import Config, HParams
from vtsrl.replay import Transition
from vtsrl.sac import init_sac, make_sac, update

ROWS, OBS = 32, 49


def _batch(reward):
    k = jax.random.split(jax.random.PRNGKey(3), 3)
    rows = dict(
        obs=jax.random.normal(k[0], (ROWS, OBS)),
        action=jax.random.uniform(k[1], (ROWS, 2), minval=-1),
        reward=reward,
        next_obs=jax.random.normal(k[2], (ROWS, OBS)),
        duration=jnp.full(ROWS, 0.05),
    )
    for field in dataclasses.fields(Transition):  # fields this test does not use: zeros
        rows.setdefault(field.name, jnp.zeros(ROWS))
    return Transition(**rows)


def _max_diff(a, b):
    return max(float(jnp.abs(x - y).max()) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.fixture(scope=module_except_in_mutation_stats)
def stepped():
    """{order: (new state with reward r1, new state with reward r2)} from one common start."""
    out = {}
    r1 = jax.random.normal(jax.random.PRNGKey(8), (ROWS,))
    for order in ("updated", "previous"):
        config = Config(algo="sac", hidden_sizes=(16, 16), batch_size=ROWS, actor_critics=order)
        sac, hp = make_sac(config), HParams.from_config(config)
        step = jax.jit(lambda s, b, k: update(sac, s, b, k, hp))
        state = init_sac(sac, jax.random.PRNGKey(4), OBS, 2, hp)
        state, _ = step(state, _batch(r1), jax.random.PRNGKey(5))  # Adam moments not at zero
        key = jax.random.PRNGKey(6)
        out[order] = (step(state, _batch(r1), key)[0], step(state, _batch(r1 + 5.0), key)[0])
    return out


def test_the_previous_order_steps_the_actor_without_the_critic_step(stepped):
    """actor_critics="previous": the reward enters only the critics' loss, so with another reward
    the critics step differently and the actor's step must not change at all. Catches the
    "previous" order taking the actor's gradient against the critics just stepped."""
    same_r, other_r = stepped["previous"]
    assert _max_diff(same_r.critic_params, other_r.critic_params) > 1e-6
    assert _max_diff(same_r.actor_params, other_r.actor_params) == 0.0


def test_the_updated_order_steps_the_actor_against_the_critics_just_stepped(stepped):
    """actor_critics="updated" (the paper's Algorithm 1): another reward changes the critic step and
    so the actor's step; and with the same batch the two orders' actors differ while their critic
    steps are identical. Catches the "updated" order using the critics before the step (or the
    target critics), and an order setting that changes the critic step."""
    same_r, other_r = stepped["updated"]
    assert _max_diff(same_r.actor_params, other_r.actor_params) > 1e-6
    previous = stepped["previous"][0]
    assert _max_diff(same_r.actor_params, previous.actor_params) > 1e-6
    # the two orders compile to different programs (and Adam scales their rounding up), so the
    # critics agree to well under one step, not to the bit
    for a, b in zip(jax.tree.leaves(same_r.critic_params), jax.tree.leaves(previous.critic_params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)  # a step is ~3e-4


# What runs before `actor_critics` ran with, for fields that now exist with another default or were
# added since (those absent from this Config are skipped): a field added later keeps old runs'
# hash only at these values, through ADDED_LATER.
EARLIER_BEHAVIOUR = dict(
    line_crossing="continue",
    line_check="chord",
    demo_fraction=0.0,
    critic_layer_norm=False,
    discount="per_step",
    goal_reward="scaled",
    line_clearance=0.0,
)


def _earlier_config(**fields):
    known = {f.name for f in dataclasses.fields(Config)}
    return Config(
        algo="sac", hidden_sizes=(16, 16), **{k: v for k, v in EARLIER_BEHAVIOUR.items() if k in known}, **fields
    )


def test_a_field_added_later_keeps_the_hash_earlier_runs_recorded():
    """093e03d8d2fa35ab is the static hash of Config(algo="sac", hidden_sizes=(16, 16)) as computed
    by vtsrl/config.py before `actor_critics` existed (commit d4c7518's parent). The clean-success
    default changed the carry itself (demonstration rows, two more replay fields, a per-episode line
    count), so those checkpoints cannot be restored and must be refused by the hash, whatever their
    field values: the earlier config no longer hashes to it. Within today's layout ADDED_LATER still
    leaves actor_critics="updated" (and map="paper", maps=()) out of the payload (recomputed here with
    hashlib) and another value changes it. Catches the ADDED_LATER rule dropped or inverted, and old
    runs let through."""
    import hashlib
    import json

    assert _earlier_config().static_hash() != "093e03d8d2fa35ab"
    config = _earlier_config(actor_critics="updated")
    # actor_critics, map, maps, line_clearance and n_step at the values every earlier run had are left
    # out (ADDED_LATER)
    ignored = {"total_steps", "eval_every_chunks", "checkpoint_every_chunks", "devices", "actor_critics", "map", "maps",
               "line_clearance", "n_step"}  # fmt: skip
    payload = {k: v for k, v in config.to_dict().items() if k not in ignored}
    expected = hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]
    assert config.static_hash() == expected
    assert _earlier_config(actor_critics="previous").static_hash() != expected


def test_a_recorded_config_without_a_field_added_later_reads_as_earlier_runs_ran(monkeypatch):
    """A run folder written before a field existed ran with the value ADDED_LATER names, whatever
    today's default: its config.json reads so (here a made-up earlier line_clearance of 0.07), and a
    recorded value is kept. Catches config_from_dict filling today's defaults into old runs."""
    from vtsrl import config as config_module

    monkeypatch.setitem(config_module.ADDED_LATER, "line_clearance", 0.07)
    recorded = Config(algo="sac").to_dict()
    del recorded["line_clearance"]
    assert config_module.config_from_dict(recorded).line_clearance == 0.07 != Config().line_clearance
    assert config_module.config_from_dict({**recorded, "line_clearance": 0.02}).line_clearance == 0.02
