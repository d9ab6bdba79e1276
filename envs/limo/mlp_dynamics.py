"""A distilled fast surrogate of the Transformer: a small MLP over the same window (`dynamics="mlp"`).

Input: the standardised window (invalid rows zeroed after standardisation) flattened, plus the
validity mask: 10 x 7 + 10 = 80 numbers; two hidden layers of 256, ReLU; output (mu_k, P) scaled and
ReLU'd like the Transformer's. About 0.17 MFLOP per window against the Transformer's 25.5.
It is trained to match the Transformer's outputs (distillation), not the recorded data.
"""

import functools

import jax
import jax.numpy as jnp
import flax.linen as nn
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


def distill(teacher_variables, train, val, key, cfg):
    """Fit an MLP to the Transformer's (mu_k, P) on the training windows, early-stopped on validation.

    Loss: squared error of both outputs in units of out_scale (the Transformer's), so mu_k and P
    weigh by their effect on the acceleration. Returns a FitResult whose best_val_loss is that loss.
    """
    import numpy as np

    from envs.limo import dynamics_fit
    from envs.limo.dynamics_data import Windows

    teacher = dynamics_fit.TRANSFORMER_APPLY

    def targets(w: Windows):
        out = _batched(teacher, teacher_variables, w)
        return np.stack([np.asarray(o) for o in out], axis=1)

    train_t, val_t = targets(train), targets(val)
    # The target rides in Windows.target so the generic epoch and its batching apply unchanged.
    train_d = Windows(train.window, train.valid, train_t.astype(np.float32))
    val_d = Windows(val.window, val.valid, val_t.astype(np.float32))
    scale = teacher_variables["norm"]["out_scale"]

    def loss(variables, batch, key=None):
        mu, power = mlp_apply(variables, batch.window, batch.valid)
        pred = jnp.stack([mu, power], axis=1)
        return jnp.mean(((pred - batch.target) / scale) ** 2)

    val_loss = jax.jit(loss)

    def val_loss_fn(variables, data):
        return float(val_loss(variables, dynamics_fit.to_device(data)))

    key_init, key_fit = jax.random.split(key)
    window = jnp.zeros((1, HISTORY_LEN, NUM_INPUT_FEATURES), jnp.float32)
    variables = DynamicsMLP().init(key_init, window, jnp.ones((1, HISTORY_LEN), bool))
    variables = {"params": variables["params"], "norm": dict(teacher_variables["norm"])}
    return dynamics_fit.fit(mlp_apply, variables, train_d, val_d, key_fit, cfg, desc="distill",
                            loss_fn=loss, val_loss_fn=val_loss_fn)


@functools.partial(jax.jit, static_argnums=0)
def _apply_jit(apply_fn, variables, window, valid):
    return apply_fn(variables, window, valid)


def _batched(apply_fn, variables, w, chunk: int = 500):
    """apply_fn over many windows, `chunk` at a time from a host loop: one compile whatever len(w)."""
    import numpy as np

    n = len(w)
    pad = -n % chunk
    window = np.concatenate([w.window, np.zeros((pad, *w.window.shape[1:]), w.window.dtype)])
    valid = np.concatenate([w.valid, np.ones((pad, *w.valid.shape[1:]), bool)])
    outs = [_apply_jit(apply_fn, variables, window[i:i + chunk], valid[i:i + chunk])
            for i in range(0, n + pad, chunk)]
    return tuple(np.concatenate([np.asarray(o[k]) for o in outs])[:n] for k in range(2))
