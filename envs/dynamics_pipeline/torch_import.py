"""Convert a PyTorch state_dict of the authors' `SimpleTransformer` into this project's variables.

The authors' module is nn.Linear(7, 128) -> nn.TransformerEncoder(nn.TransformerEncoderLayer(128, 8,
2048, 0.1, batch_first=True), 3) -> nn.Linear(128, 2) on the last position, ReLU on output 0. Keys
are found by shape and by torch's `layers.<i>.` naming, so both the authors' attribute names
(input_fc, transformer_encoder, output_fc; their unused template `transformer_block.*` is ignored)
and an nn.Sequential of the same three modules convert.

The result has mean 0, std 1 and out_scale 1 in "norm", i.e. exactly the original's arithmetic.
Note on inputs: the authors recorded AngularSpeed in the 4th column where this project feeds the
tracked heading theta (docs/reference.md, faults of the original); a model trained on their CSVs saw the former.

Needs only NumPy: pass tensors or arrays (the CLI loads the file with torch).
"""

import re

import jax.numpy as jnp
import numpy as np

from envs.limo.dynamics import HISTORY_LEN, NUM_INPUT_FEATURES
from envs.limo.transformer import D_MODEL, NUM_LAYERS

_LAYER_KEY = re.compile(r"(?:^|\.)layers\.(\d+)\.(.+)$")


def _np(t) -> np.ndarray:
    if hasattr(t, "detach"):
        t = t.detach().cpu().numpy()
    return np.asarray(t, dtype=np.float32)


def convert_state_dict(state_dict) -> dict:
    state = {k: _np(v) for k, v in state_dict.items()}
    layers: dict[int, dict] = {}
    others = {}
    for key, value in state.items():
        m = _LAYER_KEY.search(key)
        if m:
            layers.setdefault(int(m.group(1)), {})[m.group(2)] = value
        else:
            others[key] = value
    if not layers:
        raise ValueError("no TransformerEncoder layers ('...layers.<i>....') in the state_dict")

    if sorted(layers) != list(range(NUM_LAYERS)):
        raise ValueError(f"expected encoder layers 0..{NUM_LAYERS - 1}; found {sorted(layers)}")

    def linear(shape):
        hits = [k[: -len(".weight")] for k, v in others.items() if k.endswith(".weight") and v.shape == shape]
        if len(hits) != 1:
            raise ValueError(f"expected one Linear with weight shape {shape}, found {hits or 'none'}")
        return {"kernel": jnp.asarray(others[hits[0] + ".weight"].T), "bias": jnp.asarray(others[hits[0] + ".bias"])}

    params = {"input_fc": linear((D_MODEL, NUM_INPUT_FEATURES)), "output_fc": linear((2, D_MODEL))}
    params["position_embedding"] = jnp.zeros((HISTORY_LEN, D_MODEL))  # the original has none
    for i in sorted(layers):
        t = layers[i]
        dense = lambda name: {"kernel": jnp.asarray(t[name + ".weight"].T), "bias": jnp.asarray(t[name + ".bias"])}
        norm = lambda name: {"scale": jnp.asarray(t[name + ".weight"]), "bias": jnp.asarray(t[name + ".bias"])}
        params[f"layer_{i}"] = {
            "self_attn": {
                "in_proj_kernel": jnp.asarray(t["self_attn.in_proj_weight"].T),
                "in_proj_bias": jnp.asarray(t["self_attn.in_proj_bias"]),
                "out_proj": dense("self_attn.out_proj"),
            },
            "linear1": dense("linear1"),
            "linear2": dense("linear2"),
            "norm1": norm("norm1"),
            "norm2": norm("norm2"),
        }
    norm_vars = {"mean": jnp.zeros(NUM_INPUT_FEATURES), "std": jnp.ones(NUM_INPUT_FEATURES), "out_scale": jnp.ones(2)}
    return {"params": params, "norm": norm_vars}
