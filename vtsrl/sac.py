"""Soft actor-critic losses and the gradient update, shared by SAC, SEAC and MOSEAC.

As in brax's sac/losses.py, each loss is a pure function of parameters and a batch; `update`
composes them: critics first, then the actor against the new critics (or, with
Config.actor_critics = "previous", against the critics before this step, as brax does), then the
temperature, then the Polyak step of the target critics.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from vtsrl.config import Config, HParams
from vtsrl.networks import Actor, TwinCritic, sample_action
from vtsrl.replay import Transition


@struct.dataclass
class SACState:
    actor_params: dict
    critic_params: dict
    target_critic_params: dict
    log_alpha: jnp.ndarray
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState


class SAC(NamedTuple):
    actor: Actor
    critic: TwinCritic
    actor_optimizer: optax.GradientTransformation
    critic_optimizer: optax.GradientTransformation
    alpha_optimizer: optax.GradientTransformation
    target_entropy: float
    actor_against_previous_critics: bool = False  # Config.actor_critics == "previous"
    discount_per_second: bool = False  # Config.discount == "per_second": gamma ** D per step


def make_sac(config: Config) -> SAC:
    # inject_hyperparams puts the learning rate in the optimizer state, where it is a traced value
    adam = optax.inject_hyperparams(optax.adam)
    return SAC(
        actor=Actor(config.hidden_sizes, config.action_size),
        critic=TwinCritic(config.hidden_sizes, config.critic_layer_norm),
        actor_optimizer=adam(learning_rate=0.0),
        critic_optimizer=adam(learning_rate=0.0),
        alpha_optimizer=adam(learning_rate=0.0),
        target_entropy=-float(config.action_size),
        actor_against_previous_critics=config.actor_critics == "previous",
        discount_per_second=config.discount == "per_second",
    )


def _with_lr(opt_state, lr):
    opt_state.hyperparams["learning_rate"] = jnp.asarray(lr, jnp.float32)
    return opt_state


def init_sac(sac: SAC, key, obs_size: int, action_size: int, hp: HParams) -> SACState:
    k_actor, k_critic = jax.random.split(key)
    obs = jnp.zeros((1, obs_size), jnp.float32)
    action = jnp.zeros((1, action_size), jnp.float32)
    actor_params = sac.actor.init(k_actor, obs)
    critic_params = sac.critic.init(k_critic, obs, action)
    log_alpha = jnp.log(hp.init_alpha)
    return SACState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=critic_params,
        log_alpha=log_alpha,
        actor_opt=_with_lr(sac.actor_optimizer.init(actor_params), hp.actor_lr),
        critic_opt=_with_lr(sac.critic_optimizer.init(critic_params), hp.critic_lr),
        alpha_opt=_with_lr(sac.alpha_optimizer.init(log_alpha), hp.alpha_lr),
    )


def critic_loss(critic_params, sac: SAC, state: SACState, batch: Transition, key, gamma, reward_scale=1.0):
    mean, log_std = sac.actor.apply(state.actor_params, batch.next_obs)
    next_action, next_log_prob = sample_action(key, mean, log_std)
    next_q = jnp.min(sac.critic.apply(state.target_critic_params, batch.next_obs, next_action), axis=-1)
    alpha = jnp.exp(state.log_alpha)
    # terminal is 0 for time limits, so truncated episodes bootstrap
    # reward_scale multiplies the algorithm's reward here only: the scheduler and logs see R itself
    discount = gamma**batch.duration if sac.discount_per_second else gamma
    target = reward_scale * batch.reward + discount * (1.0 - batch.terminal) * (next_q - alpha * next_log_prob)
    q = sac.critic.apply(critic_params, batch.obs, batch.action)
    error = q - jax.lax.stop_gradient(target)[:, None]
    return 0.5 * jnp.mean(jnp.sum(error**2, axis=-1)), jnp.mean(q)


def actor_loss(actor_params, sac: SAC, critic_params, log_alpha, batch: Transition, key):
    mean, log_std = sac.actor.apply(actor_params, batch.obs)
    action, log_prob = sample_action(key, mean, log_std)
    q = jnp.min(sac.critic.apply(critic_params, batch.obs, action), axis=-1)
    return jnp.mean(jnp.exp(log_alpha) * log_prob - q), log_prob


def alpha_loss(log_alpha, log_prob, target_entropy):
    return jnp.mean(jnp.exp(log_alpha) * jax.lax.stop_gradient(-log_prob - target_entropy))


def _mean_over(grads, axis_name):
    """Gradients averaged over the devices of `axis_name` (each saw its own share of the batch)."""
    return grads if axis_name is None else jax.lax.pmean(grads, axis_name)


def update(sac: SAC, state: SACState, batch: Transition, key, hp: HParams, axis_name=None):
    """One update. Under shard_map, axis_name names the device axis: each device brings its own
    batch rows, the three gradients are averaged over it, and the new state is the same on every
    device. The returned metrics are this device's (the learner averages them)."""
    k_critic, k_actor = jax.random.split(key)
    (c_loss, q_mean), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(
        state.critic_params, sac, state, batch, k_critic, hp.gamma, hp.reward_scale
    )
    c_grads = _mean_over(c_grads, axis_name)
    c_updates, critic_opt = sac.critic_optimizer.update(c_grads, state.critic_opt)
    critic_params = optax.apply_updates(state.critic_params, c_updates)

    # "previous": the actor's gradient does not wait for the critic step (brax's order)
    actor_critics = state.critic_params if sac.actor_against_previous_critics else critic_params
    (a_loss, log_prob), a_grads = jax.value_and_grad(actor_loss, has_aux=True)(
        state.actor_params, sac, actor_critics, state.log_alpha, batch, k_actor
    )
    a_grads = _mean_over(a_grads, axis_name)
    a_updates, actor_opt = sac.actor_optimizer.update(a_grads, state.actor_opt)
    actor_params = optax.apply_updates(state.actor_params, a_updates)

    t_loss, t_grad = jax.value_and_grad(alpha_loss)(state.log_alpha, log_prob, sac.target_entropy)
    t_grad = _mean_over(t_grad, axis_name)
    t_update, alpha_opt = sac.alpha_optimizer.update(t_grad, state.alpha_opt)
    log_alpha = optax.apply_updates(state.log_alpha, t_update)

    target = optax.incremental_update(critic_params, state.target_critic_params, hp.tau)
    new_state = SACState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=target,
        log_alpha=log_alpha,
        actor_opt=actor_opt,
        critic_opt=critic_opt,
        alpha_opt=alpha_opt,
    )
    metrics = {
        "critic_loss": c_loss,
        "actor_loss": a_loss,
        "alpha_loss": t_loss,
        "q_mean": q_mean,
        "entropy": -jnp.mean(log_prob),
        "alpha": jnp.exp(log_alpha),
    }
    return new_state, metrics
