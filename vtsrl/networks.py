"""Actor and twin critics (flax.linen), and the tanh-squashed Gaussian policy.

Every action dimension, the duration included, is squashed by tanh and corrected exactly in the
log-probability; the original squashes the duration by ReLU6 but corrects it as if by tanh.
"""

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
_LOG_2 = 0.6931471805599453


class MLP(nn.Module):
    hidden_sizes: Sequence[int]
    out_size: int
    layer_norm: bool = False  # LayerNorm before each hidden activation (keeps critics from diverging)

    @nn.compact
    def __call__(self, x):
        for size in self.hidden_sizes:
            x = nn.Dense(size)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = nn.relu(x)
        return nn.Dense(self.out_size)(x)


class Actor(nn.Module):
    """obs -> (mean, log_std) of the Gaussian before the tanh."""

    hidden_sizes: Sequence[int]
    action_size: int

    @nn.compact
    def __call__(self, obs):
        out = MLP(self.hidden_sizes, 2 * self.action_size)(obs)
        mean, raw_log_std = jnp.split(out, 2, axis=-1)
        # tanh keeps log_std in range with a gradient everywhere (hard clipping has none outside)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(raw_log_std) + 1.0)
        return mean, log_std


class TwinCritic(nn.Module):
    """(obs, action) -> (2,) independent Q estimates."""

    hidden_sizes: Sequence[int]
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action], axis=-1)
        q1 = MLP(self.hidden_sizes, 1, self.layer_norm)(x)[..., 0]
        q2 = MLP(self.hidden_sizes, 1, self.layer_norm)(x)[..., 0]
        return jnp.stack([q1, q2], axis=-1)


def log_one_minus_tanh_sq(u):
    """log(1 - tanh(u)^2), stable for large |u|: 2 (log 2 - u - softplus(-2u))."""
    return 2.0 * (_LOG_2 - u - jax.nn.softplus(-2.0 * u))


def squashed_gaussian_log_prob(u, mean, log_std):
    """Log-density of a = tanh(u) where u ~ N(mean, exp(log_std)^2), summed over the last axis."""
    z = (u - mean) * jnp.exp(-log_std)
    gaussian = -0.5 * z**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
    return jnp.sum(gaussian - log_one_minus_tanh_sq(u), axis=-1)


def sample_action(key, mean, log_std):
    """Reparameterised sample a = tanh(mean + std * eps) and its log-probability."""
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return jnp.tanh(u), squashed_gaussian_log_prob(u, mean, log_std)


def deterministic_action(mean):
    return jnp.tanh(mean)
