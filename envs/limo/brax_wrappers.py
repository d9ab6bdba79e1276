"""LimoEnv under brax's own trainers (`brax.training.agents.*.train`).

brax's default `wrap_env_fn` is Vmap -> EpisodeWrapper -> AutoResetWrapper, and both of the last two
conflict with LimoEnv: AutoResetWrapper resets to the *first* reset's state every time (each env
would replay one start and goal forever), and EpisodeWrapper's `truncation = 1 - done` at the limit
is 0 when the env itself ends the episode at its step limit, so every time limit would count as a
termination. `wrap_for_brax` is the `wrap_env_fn` to pass instead: a plain VmapWrapper around the
auto-resetting LimoEnv (fresh random start and goal per episode), plus `info["steps"]`, which brax's
EvalWrapper reads. LimoEnv already sets `done` and `info["truncation"]`, all brax's SAC uses.

brax 0.14.2 also calls `jax.device_put_replicated`, which JAX 0.10 removed (google/brax#671);
run brax's `train` inside `device_put_replicated_shim()`.

    from brax.training.agents.sac import train as sac_train
    from envs.limo import LimoEnv
    from envs.limo.brax_wrappers import device_put_replicated_shim, wrap_for_brax

    with device_put_replicated_shim():
        make_policy, params, metrics = sac_train.train(
            environment=LimoEnv(fixed_duration=0.05), wrap_env_fn=wrap_for_brax, episode_length=500, ...)
"""

import contextlib
import io

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

with contextlib.redirect_stdout(io.StringIO()):  # mujoco's optional-warp import prints to stdout
    from brax.envs.base import Wrapper
    from brax.envs.wrappers.training import VmapWrapper

__all__ = ["EpisodeSteps", "wrap_for_brax", "device_put_replicated", "device_put_replicated_shim"]


class EpisodeSteps(Wrapper):
    """Adds info["steps"] (steps of the episode just stepped, 0 after a reset) for brax's
    EvalWrapper; everything else is LimoEnv's own (auto-reset, done, truncation)."""

    def reset(self, rng):
        state = self.env.reset(rng)
        return state.replace(info={**state.info, "steps": jnp.zeros_like(state.reward)})

    def step(self, state, action):
        state = self.env.step(state, action)
        return state.replace(info={**state.info, "steps": state.metrics["episode_steps"]})


def wrap_for_brax(env, episode_length=None, action_repeat=1, randomization_fn=None):
    """brax's `wrap_env_fn` for LimoEnv: vmap over the auto-resetting env, no Episode/AutoReset
    wrappers. `episode_length` must be the env's own limit (`max_steps`); brax uses it only for the
    length of its evaluation unroll."""
    if action_repeat != 1:
        raise ValueError(
            f"wrap_for_brax: action_repeat={action_repeat}; LimoEnv supports only 1 "
            "(a step's duration is the action's own)"
        )
    if randomization_fn is not None:
        raise ValueError("wrap_for_brax: randomization_fn must be None (it randomizes a brax System; LimoEnv has none)")
    inner = env.unwrapped if hasattr(env, "unwrapped") else env
    if not getattr(inner.config, "auto_reset", False):
        raise ValueError(
            "wrap_for_brax needs LimoEnv(auto_reset=True) (the default): brax's own AutoResetWrapper "
            "would replay the first reset's start and goal"
        )
    if episode_length is not None and episode_length != inner.config.max_steps:
        raise ValueError(
            f"wrap_for_brax: episode_length={episode_length} but LimoEnv ends episodes at "
            f"max_steps={inner.config.max_steps}; pass episode_length={inner.config.max_steps}"
        )
    return EpisodeSteps(VmapWrapper(env))


def device_put_replicated(x, devices):
    """What `jax.device_put_replicated(x, devices)` gave, from `jax.device_put`: each leaf of x
    stacked along a new leading axis of len(devices), slice i on devices[i]."""

    devices = list(devices)
    if not devices:
        raise ValueError("device_put_replicated: devices must be a non-empty sequence")
    sharding = NamedSharding(Mesh(np.array(devices), ("devices",)), P("devices"))

    def one(leaf):
        leaf = jnp.asarray(leaf)
        return jax.device_put(jnp.broadcast_to(leaf[None], (len(devices),) + leaf.shape), sharding)

    return jax.tree.map(one, x)


@contextlib.contextmanager
def device_put_replicated_shim():
    """Within the block, `jax.device_put_replicated` exists (the function above, if JAX lacks it);
    afterwards jax is as it was, so the library itself never carries it."""
    missing = "device_put_replicated" not in vars(jax)
    if missing:
        jax.device_put_replicated = device_put_replicated
    try:
        yield
    finally:
        if missing:
            del jax.device_put_replicated
