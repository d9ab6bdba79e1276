"""The learner's randomness: every key it consumes in one learning iteration (the action noise,
each update's replay draw, demonstration draw, relabelling and update noise, the warmup's uniform
actions, the carry's own split) is consumed once. Two draws from one key are the same numbers:
a replay draw keyed like the update's noise picks rows by the noise it then adds to their actions.
Each key is sent to the host as the compiled iteration runs (jax.debug.callback), so the record is
of the program training runs, not of a trace."""

from functools import partial
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tiny_config import TINY

from envs.limo import LimoEnv
from vtsrl import demonstrations
from vtsrl import learner as learner_module
from vtsrl.algorithms import env_config
from vtsrl.config import Config, HParams
from vtsrl.learner import make_learner

G = 3  # updates per iteration (not 2, split's default count): their keys must differ from each other too
CONFIG = Config(
    **{
        **TINY,
        "algo": "moseac",
        "demo_fraction": 0.25,
        "relabel_fraction": 0.5,
        "num_envs": 4,
        "batch_size": 8,
        "random_steps": 8,
        "hidden_sizes": (8,),
        "critic_layer_norm": False,
        "updates_per_iteration": G,
        "chunk_iterations": 2,
        "buffer_capacity": 64,
    }
)


class _RecordingRandom:
    """jax.random as learner.py sees it, noting the key each split or draw consumes."""

    def __init__(self, consumed):
        self._consumed = consumed

    def __getattr__(self, name):
        real = getattr(jax.random, name)
        if name not in ("split", "uniform", "randint", "normal", "bernoulli", "choice", "permutation"):
            return real

        def consuming(key, *args, **kwargs):
            _note(f"jax.random.{name}", key, self._consumed)
            return real(key, *args, **kwargs)

        return consuming


def _note(name, key, consumed):
    jax.debug.callback(lambda k: consumed.append((name, np.asarray(k).tobytes())), key)


def _recording(name, fn, key_at, consumed):
    def wrapped(*args, **kwargs):
        _note(name, args[key_at], consumed)
        return fn(*args, **kwargs)

    return wrapped


@pytest.fixture
def learner(monkeypatch):
    env = LimoEnv(env_config(CONFIG))
    # a few plausible rows of the env's shapes (steps of 0.1-0.5 s, none terminal) stand in for the
    # planner's drives
    rng = np.random.default_rng(0)
    example = learner_module._example_row(env)
    rows = jax.tree.map(lambda x: rng.uniform(-0.5, 0.5, (6,) + x.shape).astype(np.float32), example)
    rows = rows.replace(
        duration=rng.uniform(0.1, 0.5, 6).astype(np.float32),
        **{f: np.zeros(6, np.float32) for f in ("terminal", "out_of_map", "on_line")},
    )
    monkeypatch.setattr(demonstrations, "generate", lambda *a, **k: rows)
    return make_learner(CONFIG, env)


def test_every_key_of_a_learning_iteration_is_consumed_once(learner, monkeypatch):
    """Catches a replay, demonstration or relabelling draw keyed like another draw or like the
    update's noise (a fold_in index shared), the action noise keyed like the updates, the per-update
    keys not split apart or split into the wrong count, and the carry's key reused for the next iteration."""
    hp = HParams.from_config(CONFIG)
    state = jax.jit(learner.init)(jax.random.PRNGKey(3), hp)
    state, _ = jax.jit(partial(learner.run_chunk, learn=False, iterations=3))(state, hp)  # replay holds rows

    consumed = []
    recording_jax = SimpleNamespace(**{n: getattr(jax, n) for n in dir(jax) if not n.startswith("__")})
    recording_jax.random = _RecordingRandom(consumed)
    monkeypatch.setattr(learner_module, "jax", recording_jax)
    for name, at in (("sample", 1), ("sample_rows", 1), ("update", 3), ("sample_action", 0)):
        monkeypatch.setattr(learner_module, name, _recording(name, getattr(learner_module, name), at, consumed))
    after, _ = jax.jit(partial(learner.run_chunk, learn=True, iterations=1))(state, hp)
    jax.effects_barrier()

    names = [name for name, _ in consumed]
    # what one learning iteration must draw: the teeth of the check below
    assert names.count("update") == G and names.count("sample") == G and names.count("sample_rows") == G
    # splits: the carry's, the updates' and each update's relabelling
    assert names.count("sample_action") == 1 and names.count("jax.random.split") >= 1 + 1 + G
    keys = [key for _, key in consumed]
    twice = {key for key in keys if keys.count(key) > 1}
    assert not twice, [name for name, key in consumed if key in twice]
    # the next iteration's key is new too
    assert np.asarray(after.key).tobytes() not in set(keys) | {np.asarray(state.key).tobytes()}
    assert int(after.updates) == int(state.updates) + G
    for a in jax.tree.leaves(after.sac.critic_params):
        assert jnp.all(jnp.isfinite(a))
