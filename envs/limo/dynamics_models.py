"""Registers the learned dynamics models ("transformer", "mlp", checkpoint paths) and reads/writes their files.

Kept light on purpose: `import envs.limo` imports this module, so flax, orbax and the model code are
imported only when a model is actually loaded, and never torch.

A model file holds the flax variables {"params": ..., "norm": {"mean", "std", "out_scale"}}; which
model it is (Transformer or MLP, and the MLP's widths) is read from the parameter tree itself.
Two containers:
- `*.msgpack`: one file (flax.serialization), optionally stored as float16 to keep the bundled
  models small; loaded as float32. This is what `assets/` ships.
- any other path: an orbax checkpoint directory, as `dynamics_fit` writes for the best epoch.
"""

from pathlib import Path

import jax
import numpy as np

from envs.limo.dynamics import HISTORY_LEN, register_dynamics, register_path_loader
from envs.limo.mlp_dynamics import MLPDynamics

ASSETS = Path(__file__).resolve().parent / "assets"
BUNDLED_TRANSFORMER = ASSETS / "transformer.msgpack"
BUNDLED_MLP = ASSETS / "mlp.msgpack"


class DynamicsFileError(ValueError):
    """A dynamics model file that is missing parts or is not one."""


def load_variables(path) -> dict:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"dynamics checkpoint {str(path)!r} does not exist")
    try:
        if path.suffix == ".msgpack":
            from flax import serialization

            tree = serialization.msgpack_restore(path.read_bytes())
        else:
            import orbax.checkpoint as ocp

            tree = ocp.StandardCheckpointer().restore(path.absolute())
    except Exception as error:  # msgpack's and orbax's errors on a truncated or foreign file
        raise DynamicsFileError(
            f"{str(path)!r} is not a readable dynamics model file ({type(error).__name__}: {error})"
        ) from error
    if not (isinstance(tree, dict) and {"params", "norm"} <= set(tree)):
        raise DynamicsFileError(
            f"{str(path)!r} is not a dynamics model file: expected keys 'params' and 'norm', "
            f"found {sorted(tree) if isinstance(tree, dict) else type(tree).__name__}"
        )
    tree = jax.tree.map(lambda a: jax.numpy.asarray(np.asarray(a, np.float32)), tree)
    params = tree["params"]
    if "layer_0" in params and "position_embedding" not in params:
        # a Transformer of the original architecture (an import, an older fit): no position embedding
        rows, width = HISTORY_LEN, params["input_fc"]["kernel"].shape[1]
        tree = {**tree, "params": {**params, "position_embedding": jax.numpy.zeros((rows, width), jax.numpy.float32)}}
    return tree


def model_kind(variables) -> str:
    """ "transformer" for a variables tree with encoder layers, "mlp" for one with hidden layers."""
    params = variables["params"]
    if "layer_0" in params:
        return "transformer"
    if "hidden_0" in params:
        return "mlp"
    raise ValueError(f"unknown dynamics parameter tree with top-level keys {sorted(params)}")


def model_from_variables(variables, chunk_size=None):
    """The DynamicsModel for a variables tree: the Transformer or the MLP (model_kind)."""
    if model_kind(variables) == "transformer":
        from envs.limo.transformer import DEFAULT_CHUNK, TransformerDynamics

        return TransformerDynamics(variables, chunk_size=chunk_size or DEFAULT_CHUNK)

    return MLPDynamics(variables)


def load_model(path, chunk_size=None):
    return model_from_variables(load_variables(path), chunk_size)


def _bundled(path):
    def loader():
        if not path.exists():
            raise FileNotFoundError(
                f"the bundled dynamics model {path} is missing; build it with "
                "`python -m experiments.dynamics.studies bundle` (see experiments/dynamics/README.md)"
            )
        return load_model(path)

    return loader


register_dynamics("transformer", _bundled(BUNDLED_TRANSFORMER))
register_dynamics("mlp", _bundled(BUNDLED_MLP))
register_path_loader(load_model)
