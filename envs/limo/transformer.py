"""The paper's Transformer dynamics model in flax.linen, and its DynamicsModel wrapper for the env.

Architecture (docs/reference.md, "Dynamics model"; the authors' `SimpleTransformer`): Linear(7 -> 128),
3 post-LayerNorm encoder layers (d_model 128, 8 heads, feed-forward 2048, ReLU, dropout 0.1 in
training only), Linear(128 -> 2) on the last position, mu_k through a ReLU, and no final
LayerNorm, as in the original. Parameter names follow torch's `nn.TransformerEncoderLayer` so that
`torch_import` is a renaming.

One addition to the original: a learned position embedding (one 128-vector per row of the window,
added after input_fc). Without it self-attention sees the window as a set, and cannot tell the
previous row (the hold whose command still drives for the dead time, and from whose end the new
hold starts) from the nine others: fitted on the robot simulator's recordings the original's
architecture stopped near 18 mm per step, where with the embedding it fits much closer (the
numbers: experiments/dynamics/README.md). An imported torch model gets zeros: the original exactly.

Two things are added around that architecture, both held in the variable collection "norm" next to
"params" (so a checkpoint carries them): the input is standardised, (window - mean) / std, and the
two outputs are multiplied by `out_scale`. Training sets them from the data; an imported torch model
gets mean 0, std 1, out_scale 1, which is the original exactly.

Only the last position's output is used, so the last encoder layer computes only the last query
(keys and values still come from every valid row): 25.5 of the 35.6 MFLOP of a full forward.
"""

import math
from typing import Optional

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from envs.limo.dynamics import HISTORY_LEN, NUM_INPUT_FEATURES

D_MODEL = 128
NUM_HEADS = 8
D_FF = 2048
NUM_LAYERS = 3
DROPOUT = 0.1
DEFAULT_CHUNK = 128  # envs per lax.map step under vmap (fastest at 256-4,096 envs here; benchmarks/bench_dynamics.py)


class SelfAttention(nn.Module):
    """Multi-head attention with torch's fused in_proj layout; `last_only` computes one query."""

    d_model: int = D_MODEL
    num_heads: int = NUM_HEADS
    dropout: float = DROPOUT

    @nn.compact
    def __call__(self, x, valid, *, last_only: bool, train: bool):
        d, h = self.d_model, self.num_heads
        dh = d // h
        init = nn.initializers.xavier_uniform()
        w_in = self.param("in_proj_kernel", init, (d, 3 * d))
        b_in = self.param("in_proj_bias", nn.initializers.zeros, (3 * d,))
        if last_only:
            q = x[:, -1:] @ w_in[:, :d] + b_in[:d]
            kv = x @ w_in[:, d:] + b_in[d:]
            k, v = kv[..., :d], kv[..., d:]
        else:
            qkv = x @ w_in + b_in
            q, k, v = qkv[..., :d], qkv[..., d : 2 * d], qkv[..., 2 * d :]
        batch, tq, tk = x.shape[0], q.shape[1], x.shape[1]
        q = q.reshape(batch, tq, h, dh) * (1.0 / math.sqrt(dh))
        k = k.reshape(batch, tk, h, dh)
        v = v.reshape(batch, tk, h, dh)
        scores = jnp.einsum("bqhd,bkhd->bhqk", q, k)
        # Key-padding mask: zero rows of a fresh history must not be attended to. The last row is
        # always valid, so no query sees only masked keys.
        scores = jnp.where(valid[:, None, None, :], scores, jnp.finfo(scores.dtype).min)
        weights = jax.nn.softmax(scores, axis=-1)
        weights = nn.Dropout(self.dropout, deterministic=not train)(weights)
        out = jnp.einsum("bhqk,bkhd->bqhd", weights, v).reshape(batch, tq, d)
        return nn.Dense(d, name="out_proj")(out)


class EncoderLayer(nn.Module):
    """torch's TransformerEncoderLayer with norm_first=False (post-LayerNorm), ReLU."""

    d_model: int = D_MODEL
    num_heads: int = NUM_HEADS
    d_ff: int = D_FF
    dropout: float = DROPOUT

    @nn.compact
    def __call__(self, x, valid, *, last_only: bool, train: bool):
        drop = lambda y: nn.Dropout(self.dropout, deterministic=not train)(y)
        attn = SelfAttention(self.d_model, self.num_heads, self.dropout, name="self_attn")(
            x, valid, last_only=last_only, train=train
        )
        residual = x[:, -1:] if last_only else x
        # torch's LayerNorm eps is 1e-5 (flax's default is 1e-6).
        y = nn.LayerNorm(epsilon=1e-5, name="norm1")(residual + drop(attn))
        ff = nn.Dense(self.d_ff, name="linear1")(y)
        ff = nn.Dense(self.d_model, name="linear2")(drop(nn.relu(ff)))
        return nn.LayerNorm(epsilon=1e-5, name="norm2")(y + drop(ff))


class DynamicsTransformer(nn.Module):
    """window (B, 10, 7), valid (B, 10) bool -> (mu_k (B,), P (B,))."""

    d_model: int = D_MODEL
    num_heads: int = NUM_HEADS
    d_ff: int = D_FF
    num_layers: int = NUM_LAYERS
    dropout: float = DROPOUT
    last_query_only: bool = True  # False: the full computation, kept for the equality test

    @nn.compact
    def __call__(self, window, valid, train: bool = False):
        nf = window.shape[-1]
        mean = self.variable("norm", "mean", jnp.zeros, (nf,), jnp.float32).value
        std = self.variable("norm", "std", jnp.ones, (nf,), jnp.float32).value
        out_scale = self.variable("norm", "out_scale", jnp.ones, (2,), jnp.float32).value
        x = nn.Dense(self.d_model, name="input_fc")((window - mean) / std)
        x = x + self.param("position_embedding", nn.initializers.normal(0.02), (window.shape[-2], self.d_model))
        for i in range(self.num_layers):
            last_only = self.last_query_only and i == self.num_layers - 1
            x = EncoderLayer(self.d_model, self.num_heads, self.d_ff, self.dropout, name=f"layer_{i}")(
                x, valid, last_only=last_only, train=train
            )
        out = nn.Dense(2, name="output_fc")(x[:, -1]) * out_scale
        return nn.relu(out[:, 0]), out[:, 1]


def forward_flops(
    d_model=D_MODEL,
    d_ff=D_FF,
    num_layers=NUM_LAYERS,
    seq=HISTORY_LEN,
    features=NUM_INPUT_FEATURES,
    last_query_only=True,
) -> int:
    """Multiply-adds x 2 of one window's forward: matmuls and attention products only."""

    def layer(tq):
        proj = 2 * seq * d_model * 2 * d_model + 2 * tq * d_model * d_model  # K, V for all rows; Q
        attn = 2 * 2 * tq * seq * d_model  # scores and weighted values
        return proj + attn + 2 * tq * d_model * d_model + 2 * 2 * tq * d_model * d_ff

    total = 2 * seq * features * d_model + 2 * d_model * 2  # the position embedding is an addition
    for i in range(num_layers):
        total += layer(1 if (last_query_only and i == num_layers - 1) else seq)
    return total


def init_variables(key, model: Optional[DynamicsTransformer] = None) -> dict:
    model = model or DynamicsTransformer()
    window = jnp.zeros((1, HISTORY_LEN, NUM_INPUT_FEATURES), jnp.float32)
    valid = jnp.ones((1, HISTORY_LEN), bool)
    return jax.tree.map(jnp.asarray, model.init(key, window, valid))


def apply_chunked(apply_fn, variables, window, valid, chunk: int):
    """apply_fn over a batch (B, ...) in chunks of `chunk` rows with lax.map.

    Why: at 1,024+ envs one big call streams a (B*10, 2048) activation through memory; chunks of a
    few hundred keep it in cache (measured in benchmarks/bench_dynamics.py).
    """
    batch = window.shape[0]
    if batch <= chunk:
        return apply_fn(variables, window, valid)
    n = -(-batch // chunk)
    pad = n * chunk - batch
    window = jnp.pad(window, ((0, pad), (0, 0), (0, 0)))
    valid = jnp.pad(valid, ((0, pad), (0, 0)), constant_values=True)  # padded rows: no empty mask
    mu, power = jax.lax.map(
        lambda wv: apply_fn(variables, *wv), (window.reshape(n, chunk, *window.shape[1:]), valid.reshape(n, chunk, -1))
    )
    return mu.reshape(-1)[:batch], power.reshape(-1)[:batch]


@struct.dataclass
class TransformerDynamics:
    """A trained DynamicsTransformer as the env's DynamicsModel: one window -> (mu_k, P).

    The env calls it per environment and vmaps; a custom vmap rule turns that into one batched
    forward, run in chunks of `chunk_size` envs (lax.map). Forward only: it is not differentiable.
    """

    variables: dict
    chunk_size: int = struct.field(pytree_node=False, default=DEFAULT_CHUNK)
    name: str = struct.field(pytree_node=False, default="transformer")

    def apply_batch(self, variables, window, valid):
        return DynamicsTransformer().apply(variables, window, valid)

    def __call__(self, window, valid):
        return per_env_call(self.apply_batch, self.chunk_size)(self.variables, window, valid)


def per_env_call(apply_batch, chunk_size: int):
    """(variables, window (10, 7), valid (10,)) -> (mu_k, P), batched by chunks under vmap."""

    @jax.custom_batching.custom_vmap
    def call(variables, window, valid):
        mu, power = apply_batch(variables, window[None], valid[None])
        return mu[0], power[0]

    @call.def_vmap
    def _rule(axis_size, in_batched, variables, window, valid):
        var_batched, window_batched, valid_batched = in_batched
        if any(jax.tree.leaves(var_batched)):  # a batch of models: no shared weights to chunk over
            axes = (
                jax.tree.map(lambda b: 0 if b else None, var_batched),
                0 if window_batched else None,
                0 if valid_batched else None,
            )
            return jax.vmap(call.fun, in_axes=axes)(variables, window, valid), (True, True)
        if not window_batched:
            window = jnp.broadcast_to(window, (axis_size, *window.shape))
        if not valid_batched:
            valid = jnp.broadcast_to(valid, (axis_size, *valid.shape))
        return apply_chunked(apply_batch, variables, window, valid, chunk_size), (True, True)

    return call
