"""A distilled fast surrogate of the Transformer: a small MLP over the same window (`dynamics="mlp"`).

Input: the standardised window (invalid rows zeroed after standardisation) flattened, plus the
validity mask: 10 x 7 + 10 = 80 numbers; two hidden layers of 256, ReLU; output (mu_k, P) scaled and
ReLU'd like the Transformer's. About 0.17 MFLOP per window against the Transformer's 25.5.
It is trained to match the Transformer's outputs (distillation), not the recorded data.
"""

import flax.linen as nn
import jax.numpy as jnp
from flax import struct

from envs.limo.dynamics import HISTORY_LEN, NUM_INPUT_FEATURES

HIDDEN = (256, 256)


class DynamicsMLP(nn.Module):
    hidden: tuple = HIDDEN

    @nn.compact
    def __call__(self, window, valid, train: bool = False):
        del train
        nf = window.shape[-1]
        mean = self.variable("norm", "mean", jnp.zeros, (nf,), jnp.float32).value
        std = self.variable("norm", "std", jnp.ones, (nf,), jnp.float32).value
        out_scale = self.variable("norm", "out_scale", jnp.ones, (2,), jnp.float32).value
        x = ((window - mean) / std) * valid[..., None]  # a zero row means "no data", whatever the mean
        x = jnp.concatenate([x.reshape(x.shape[0], -1), valid.astype(x.dtype)], axis=-1)
        for i, width in enumerate(self.hidden):
            x = nn.relu(nn.Dense(width, name=f"hidden_{i}")(x))
        out = nn.Dense(2, name="output")(x) * out_scale
        return nn.relu(out[:, 0]), out[:, 1]


def mlp_flops(hidden=HIDDEN) -> int:
    widths = (HISTORY_LEN * NUM_INPUT_FEATURES + HISTORY_LEN, *hidden, 2)
    return sum(2 * a * b for a, b in zip(widths[:-1], widths[1:]))


def _hidden_of(variables) -> tuple:
    params = variables["params"]
    return tuple(params[f"hidden_{i}"]["kernel"].shape[1] for i in range(len(params) - 1))


def mlp_apply(variables, window, valid, train=False, key=None):
    del train, key
    return DynamicsMLP(_hidden_of(variables)).apply(variables, window, valid)


MLP_APPLY = mlp_apply


@struct.dataclass
class MLPDynamics:
    """The MLP as the env's DynamicsModel; plain vmap batches it well (it is small)."""

    variables: dict
    name: str = struct.field(pytree_node=False, default="mlp")

    def __call__(self, window, valid):
        mu, power = mlp_apply(self.variables, window[None], valid[None])
        return mu[0], power[0]
