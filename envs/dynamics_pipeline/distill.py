"""Distillation: the small MLP surrogate (envs.limo.mlp_dynamics) fitted to the Transformer's outputs
on recorded windows, so the env can run the fast model where the Transformer is too slow."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs.dynamics_pipeline import dynamics_fit
from envs.dynamics_pipeline.dynamics_data import Windows
from envs.limo.dynamics import HISTORY_LEN, NUM_INPUT_FEATURES
from envs.limo.mlp_dynamics import DynamicsMLP, mlp_apply


def distill(teacher_variables, train, val, key, cfg):
    """Fit an MLP to the Transformer's (mu_k, P) on the training windows, early-stopped on validation.

    Loss: squared error of both outputs in units of out_scale (the Transformer's), so mu_k and P
    weigh by their effect on the acceleration. Returns a FitResult whose best_val_loss is that loss.
    """
    teacher = dynamics_fit.TRANSFORMER_APPLY

    def targets(w: Windows):
        out = batched_apply(teacher, teacher_variables, w)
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
    return dynamics_fit.fit(
        mlp_apply, variables, train_d, val_d, key_fit, cfg, desc="distill", loss_fn=loss, val_loss_fn=val_loss_fn
    )


@functools.partial(jax.jit, static_argnums=0)
def _apply_jit(apply_fn, variables, window, valid):
    return apply_fn(variables, window, valid)


def batched_apply(apply_fn, variables, w, chunk: int = 500):
    """apply_fn over many windows, `chunk` at a time from a host loop: one compile whatever len(w)."""
    n = len(w)
    pad = -n % chunk
    window = np.concatenate([w.window, np.zeros((pad, *w.window.shape[1:]), w.window.dtype)])
    valid = np.concatenate([w.valid, np.ones((pad, *w.valid.shape[1:]), bool)])
    outs = [
        _apply_jit(apply_fn, variables, window[i : i + chunk], valid[i : i + chunk]) for i in range(0, n + pad, chunk)
    ]
    return tuple(np.concatenate([np.asarray(o[k]) for o in outs])[:n] for k in range(2))
