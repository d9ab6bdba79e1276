"""The soft actor-critic update through its public entry point, `vtsrl.sac.update`, each piece
checked against an independent computation: the Polyak step of the target critics, the direction
and size of the temperature's step, the critic target with reward_scale, and the log-probability of
a sampled action (scipy). Networks are pinned to constant outputs where that makes the expected
value a hand computation."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from vtsrl.config import Config, HParams
from vtsrl.networks import sample_action
from vtsrl.replay import Transition
from vtsrl.sac import init_sac, make_sac, update

OBS = 49
ROWS = 64
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # the actor's log_std range (documented in vtsrl.networks)


def _batch(action_size, seed=0, **given):
    """A Transition of ROWS random rows; fields not given (or added later) are zeros per row."""
    k = jax.random.split(jax.random.PRNGKey(seed), 4)
    rows = dict(
        obs=jax.random.normal(k[0], (ROWS, OBS)),
        action=jax.random.uniform(k[1], (ROWS, action_size), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (ROWS,)),
        next_obs=jax.random.normal(k[3], (ROWS, OBS)),
        duration=jnp.full((ROWS,), 0.05),
    )
    rows.update(given)
    for field in dataclasses.fields(Transition):
        rows.setdefault(field.name, jnp.zeros((ROWS,)))
    return Transition(**rows)


def _last_dense(mlp: dict) -> str:
    return max((k for k in mlp if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))


def _pin_output(params, bias):
    """Every MLP of `params` made to output `bias` whatever its input (last layer's kernel zeroed)."""
    params = jax.tree.map(lambda x: x, params)  # a copy
    for mlp in params["params"].values():
        last = _last_dense(mlp)
        mlp[last] = {
            "kernel": jnp.zeros_like(mlp[last]["kernel"]),
            "bias": jnp.broadcast_to(jnp.asarray(bias, jnp.float32), mlp[last]["bias"].shape),
        }
    return params


def _raw_log_std(log_std):
    """The pre-squash output that makes the actor's log_std equal `log_std`."""
    return math.atanh((log_std - LOG_STD_MIN) / (0.5 * (LOG_STD_MAX - LOG_STD_MIN)) - 1.0)


def _setup(tau=0.005, gamma=0.95, reward_scale=1.0, init_alpha=0.12, algo="sac", critic_lr=3e-4, **fields):
    config = Config(
        algo=algo,
        hidden_sizes=(16, 16),
        batch_size=ROWS,
        tau=tau,
        gamma=gamma,
        reward_scale=reward_scale,
        init_alpha=init_alpha,
        critic_lr=critic_lr,
        **fields,
    )
    # one SAC per algo: the fields varied here are traced hyperparameters, so one program serves all
    sac, hp = _SACS.setdefault(algo, make_sac(config)), HParams.from_config(config)
    state = init_sac(sac, jax.random.PRNGKey(1), OBS, config.action_size, hp)
    return config, sac, hp, state


_COMPILED, _SACS = {}, {}


def _update(sac, hp):
    """The jitted update, compiled once per SAC (hp is a traced input, so every test's
    hyperparameters share one program; an eager update dispatches each op alone, many times slower)."""
    if sac not in _COMPILED:
        _COMPILED[sac] = jax.jit(lambda state, batch, key, hp: update(sac, state, batch, key, hp))
    return lambda state, batch, key: _COMPILED[sac](state, batch, key, hp)


def _leaves(tree):
    return [np.asarray(x, np.float64) for x in jax.tree.leaves(tree)]


def test_target_critics_take_a_polyak_step_toward_the_new_critics():
    """target' = tau * critics' + (1 - tau) * target, leaf by leaf (NumPy). Catches the arguments of
    the Polyak step swapped (tau * target + (1 - tau) * critics'), tau replaced by 1 - tau, or the
    target tracking the critics before their step."""
    tau = 0.3
    config, sac, hp, state = _setup(tau=tau)
    batch = _batch(config.action_size)
    step = _update(sac, hp)
    for seed in range(3):  # a few steps first, so the target is no longer a copy of the critics
        state, _ = step(state, batch, jax.random.PRNGKey(10 + seed))
    before_target = _leaves(state.target_critic_params)
    assert max(np.abs(a - b).max() for a, b in zip(before_target, _leaves(state.critic_params))) > 1e-4
    new, _ = step(state, batch, jax.random.PRNGKey(20))
    new_critics = _leaves(new.critic_params)
    assert max(np.abs(a - b).max() for a, b in zip(new_critics, _leaves(state.critic_params))) > 1e-5
    for got, old, fresh in zip(_leaves(new.target_critic_params), before_target, new_critics):
        np.testing.assert_allclose(got, tau * fresh + (1 - tau) * old, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("log_std,direction", [(-0.7, -1.0), (-4.5, +1.0)])
def test_temperature_falls_when_entropy_is_above_target_and_rises_below(log_std, direction):
    """Adam's first step moves log_alpha by -alpha_lr * sign(d loss / d log_alpha), and the loss
    alpha * (-log p - target_entropy) has that gradient's sign equal to entropy - target. With the
    actor pinned to N(0, exp(log_std)) before the tanh, the entropy is known (scipy quadrature):
    above -dim(A) = -2 at log_std -0.7, below it at -4.5. Catches the loss's sign flipped, the
    entropy term's sign flipped, or the target entropy dropped."""
    config, sac, hp, state = _setup()
    dims = config.action_size  # the actor outputs (mean, raw log_std) per dim
    state = state.replace(actor_params=_pin_output(state.actor_params, [0.0] * dims + [_raw_log_std(log_std)] * dims))
    std = math.exp(log_std)
    # entropy of a = tanh(u), u ~ N(0, std): H(u) + E[log(1 - tanh(u)^2)], per dimension
    h_u = 0.5 * math.log(2 * math.pi * math.e * std**2)
    correction = stats.norm(0, std).expect(lambda u: math.log(1 - math.tanh(u) ** 2), lb=-12 * std, ub=12 * std)
    entropy = config.action_size * (h_u + correction)
    target_entropy = -config.action_size
    assert np.sign(entropy - target_entropy) == -direction and abs(entropy - target_entropy) > 0.5
    new, metrics = _update(sac, hp)(state, _batch(config.action_size), jax.random.PRNGKey(0))
    # the batch estimate of the entropy agrees with the integral (so the sign is not a sampling accident)
    assert float(metrics["entropy"]) == pytest.approx(entropy, abs=0.3)
    step = float(new.log_alpha) - math.log(config.init_alpha)
    assert step == pytest.approx(direction * config.alpha_lr, rel=1e-3)


def test_critic_target_scales_the_reward_by_reward_scale_and_bootstraps_with_gamma():
    """With every critic pinned to the constant c (so Q = c and the target critics' next Q = c) and a
    temperature ~ 0, the loss is 0.5 * mean over rows of 2 (c - target)^2 with target =
    reward_scale * r + gamma * (1 - terminal) * c, computed here in NumPy. Catches reward_scale
    dropped or applied to the bootstrap too, gamma dropped, and terminal rows bootstrapping."""
    c, scale, gamma = 1.7, 3.0, 0.9
    config, sac, hp, state = _setup(reward_scale=scale, gamma=gamma, init_alpha=1e-12)
    critics = _pin_output(state.critic_params, c)
    state = state.replace(critic_params=critics, target_critic_params=critics)
    terminal = (jnp.arange(ROWS) % 3 == 0).astype(jnp.float32)
    batch = _batch(config.action_size, terminal=terminal)
    _, metrics = _update(sac, hp)(state, batch, jax.random.PRNGKey(0))
    target = scale * np.asarray(batch.reward, np.float64) + gamma * (1 - np.asarray(terminal)) * c
    expected = 0.5 * np.mean(2 * (c - target) ** 2)
    assert float(metrics["critic_loss"]) == pytest.approx(expected, rel=1e-5)
    assert float(metrics["q_mean"]) == pytest.approx(c, rel=1e-6)


def test_sampled_log_prob_is_the_density_of_the_squashed_sample():
    """sample_action's log-probability equals scipy's density of u = atanh(a) under N(mean, std)
    minus log(1 - a^2), summed over dims: the change of variables taken at the sample itself.
    Catches the log-prob taken at tanh(u) instead of u, at the noise instead of u, without the
    tanh correction, or with the correction's sign flipped."""
    key = jax.random.PRNGKey(7)
    rng = np.random.default_rng(0)
    mean = jnp.asarray(rng.uniform(-1.0, 1.0, (500, 3)), jnp.float32)
    log_std = jnp.asarray(rng.uniform(-2.5, -0.5, (500, 3)), jnp.float32)
    action, log_prob = sample_action(key, mean, log_std)
    a = np.asarray(action, np.float64)
    assert np.abs(a).max() < 0.999  # atanh stays accurate in float32
    u = np.arctanh(a)
    expected = np.sum(
        stats.norm.logpdf(u, np.asarray(mean, np.float64), np.exp(np.asarray(log_std, np.float64))) - np.log(1 - a**2),
        axis=-1,
    )
    np.testing.assert_allclose(np.asarray(log_prob), expected, rtol=1e-3, atol=2e-3)
    # the samples are spread: a wrong point of evaluation could not agree by accident
    assert np.std(u - np.asarray(mean)) > 0.1


def test_probe_the_update_learns_a_one_step_task_in_seconds():
    """A probe task (as rejax's probe envs): one-step episodes whose reward is highest at an action
    that depends on the observation's first entry, r = 1 - 4 (a0 - 0.6 tanh(obs0))^2. Through `update` alone the
    critic must learn the reward (terminal rows: Q = r) and the actor its argmax. A broken critic
    target (bootstrapping from a terminal row) or a flipped actor loss fails it (both tried)."""
    config = Config(algo="sac", hidden_sizes=(64, 64), batch_size=256, actor_lr=1e-3, critic_lr=1e-3)
    sac, hp = make_sac(config), HParams.from_config(config)
    state = init_sac(sac, jax.random.PRNGKey(0), OBS, 2, hp)

    def target_action(obs):
        return 0.6 * jnp.tanh(obs[:, 0])

    def rows(key, count):
        k_obs, k_action = jax.random.split(key)
        obs = jnp.zeros((count, OBS)).at[:, 0].set(jax.random.normal(k_obs, (count,)))  # one informative input
        action = jax.random.uniform(k_action, (count, 2), minval=-1, maxval=1)
        reward = 1.0 - 4.0 * (action[:, 0] - target_action(obs)) ** 2
        terminal = jnp.ones((count,))
        return obs, action, reward, terminal

    @jax.jit
    def train(state, key):
        def one(state, key):
            k_rows, k_update = jax.random.split(key)
            obs, action, reward, terminal = rows(k_rows, 256)
            batch = _batch(2, obs=obs, action=action, reward=reward, terminal=terminal, next_obs=obs)
            state, _ = update(sac, state, batch, k_update, hp)
            return state, None

        return jax.lax.scan(one, state, jax.random.split(key, 600))[0]

    obs, action, reward, _ = rows(jax.random.PRNGKey(99), 2048)  # held-out rows

    def action_error(state):
        mean, _ = sac.actor.apply(state.actor_params, obs)
        return float(jnp.mean(jnp.abs(jnp.tanh(mean[:, 0]) - target_action(obs))))

    def critic_error(state):
        q = jnp.min(sac.critic.apply(state.critic_params, obs, action), axis=-1)
        return float(jnp.mean(jnp.abs(q - reward)))

    before = action_error(state), critic_error(state)
    state = train(state, jax.random.PRNGKey(1))
    after = action_error(state), critic_error(state)
    assert before[0] > 0.2 and before[1] > 0.5  # the task is not solved by the initial networks
    assert after[0] < 0.1, f"actor: mean |a0 - target| {after[0]:.3f} (was {before[0]:.3f})"
    assert after[1] < 0.15, f"critic: mean |Q - r| {after[1]:.3f} (was {before[1]:.3f})"


def test_the_update_reports_each_loss_of_the_sac_formulas_computed_here_in_numpy():
    """Random networks (no pinning, so the twin critics differ row by row), gamma and reward_scale
    apart, some terminal rows. The critic loss, the actor loss (against the critics just updated)
    and the temperature's loss are recomputed in NumPy from the networks' outputs on the same
    sampled actions. Catches the actor loss's Q with the wrong sign or the min over both critics
    and rows, the entropy term divided, the temperature loss's target entropy or log-prob with the
    wrong sign or divided, gamma or reward_scale dropped from the update's call, and the entropy
    reported with the wrong sign."""
    scale, gamma, alpha = 3.0, 0.9, 0.2
    config, sac, hp, state = _setup(reward_scale=scale, gamma=gamma, init_alpha=alpha)
    state = state.replace(target_critic_params=jax.tree.map(lambda x: 0.5 * x, state.critic_params))
    terminal = (jnp.arange(ROWS) % 3 == 0).astype(jnp.float32)
    batch = _batch(config.action_size, terminal=terminal)
    key = jax.random.PRNGKey(7)
    new_state, metrics = _update(sac, hp)(state, batch, key)
    k_critic, k_actor = jax.random.split(key)
    f64 = lambda x: np.asarray(x, np.float64)

    next_action, next_log_prob = sample_action(k_critic, *sac.actor.apply(state.actor_params, batch.next_obs))
    next_q = f64(sac.critic.apply(state.target_critic_params, batch.next_obs, next_action)).min(axis=1)
    target = scale * f64(batch.reward) + gamma * (1 - f64(terminal)) * (next_q - alpha * f64(next_log_prob))
    q = f64(sac.critic.apply(state.critic_params, batch.obs, batch.action))
    assert q.shape == (ROWS, 2) and not np.allclose(q[:, 0], q[:, 1])
    critic = 0.5 * np.mean(np.sum((q - target[:, None]) ** 2, axis=1))
    assert float(metrics["critic_loss"]) == pytest.approx(critic, rel=1e-4)

    action, log_prob = sample_action(k_actor, *sac.actor.apply(state.actor_params, batch.obs))
    q_new = f64(sac.critic.apply(new_state.critic_params, batch.obs, action)).min(axis=1)
    log_prob = f64(log_prob)
    assert float(metrics["actor_loss"]) == pytest.approx(np.mean(alpha * log_prob - q_new), rel=1e-4, abs=1e-6)
    temperature = np.mean(alpha * (-log_prob - sac.target_entropy))
    assert float(metrics["alpha_loss"]) == pytest.approx(temperature, rel=1e-4, abs=1e-6)
    assert float(metrics["entropy"]) == pytest.approx(-np.mean(log_prob), rel=1e-4, abs=1e-6)


@pytest.mark.parametrize("layer_norm", [True, False])
def test_the_critics_make_sac_builds_follow_the_configs_layer_norm_recomputed_in_numpy(layer_norm):
    """make_sac's twin critics are two MLPs on (obs, action), with LayerNorm before each hidden
    ReLU exactly when Config.critic_layer_norm says so. Recomputed in NumPy from the parameters
    (the LayerNorm scales and offsets moved off 1 and 0 so that they count). Catches the config's
    flag dropped on the way to the critic, and either critic reading the other's layers."""
    config = Config(hidden_sizes=(16, 16), critic_layer_norm=layer_norm)
    sac = make_sac(config)
    obs = np.asarray(jax.random.normal(jax.random.PRNGKey(3), (5, OBS)))
    action = np.asarray(jax.random.uniform(jax.random.PRNGKey(4), (5, config.action_size), minval=-1, maxval=1))
    params = sac.critic.init(jax.random.PRNGKey(5), obs, action)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(6), len(leaves))
    params = jax.tree_util.tree_unflatten(
        treedef, [leaf + 0.3 * jax.random.normal(k, leaf.shape) for leaf, k in zip(leaves, keys)]
    )
    names = {name for mlp in params["params"].values() for name in mlp}
    assert any(name.startswith("LayerNorm") for name in names) == layer_norm

    def mlp(p):
        x = np.concatenate([obs, action], axis=1).astype(np.float64)
        for layer in range(len(config.hidden_sizes)):
            x = x @ np.asarray(p[f"Dense_{layer}"]["kernel"], np.float64) + np.asarray(p[f"Dense_{layer}"]["bias"])
            if layer_norm:
                norm = p[f"LayerNorm_{layer}"]
                x = (x - x.mean(axis=1, keepdims=True)) / np.sqrt(x.var(axis=1, keepdims=True) + 1e-6)
                x = x * np.asarray(norm["scale"]) + np.asarray(norm["bias"])
            x = np.maximum(x, 0.0)
        last = p[f"Dense_{len(config.hidden_sizes)}"]
        return (x @ np.asarray(last["kernel"], np.float64) + np.asarray(last["bias"]))[:, 0]

    want = np.stack([mlp(params["params"]["MLP_0"]), mlp(params["params"]["MLP_1"])], axis=1)
    np.testing.assert_allclose(np.asarray(sac.critic.apply(params, obs, action)), want, rtol=1e-4, atol=1e-5)
