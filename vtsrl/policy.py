"""policy.npz (written by the trainer) read back: checked arrays and metadata, and the JAX reference
of the deployed policy, its deterministic action in the robot's units.

Reading needs only NumPy, so the ONNX conversion can use it without JAX; JAX is imported only by
`reference_action`, the ground truth an export is verified against.
"""

import functools
import json
from pathlib import Path

import numpy as np

POLICY_FILE = "policy.npz"  # the final policy of a run
BEST_POLICY_FILE = "policy_best.npz"  # its best evaluated policy
META_KEYS = (
    "algo",
    "hidden_sizes",
    "action_size",
    "obs_size",
    "d_min",
    "d_max",
    "fixed_duration",
    "static_hash",
    "version",
)


class PolicyFileError(ValueError):
    pass


def dense_name(layer: int) -> str:
    """Flattened flax name of the layer-th Dense of the actor's MLP (the last one is the output)."""
    return f"params/MLP_0/Dense_{layer}"


def read_policy(path) -> tuple[dict, dict]:
    """-> (flat arrays by flax name, metadata); raises PolicyFileError naming what is missing."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except FileNotFoundError:
        raise
    except Exception as error:  # a truncated or foreign file: zipfile, pickle and value errors alike
        raise PolicyFileError(f"{path} is not a readable policy file ({type(error).__name__}: {error})") from error
    if "__meta__" not in arrays:
        raise PolicyFileError(f"{path} has no __meta__ entry: it was not written by vtsrl's trainer")
    meta = json.loads(str(arrays.pop("__meta__")))
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise PolicyFileError(f"{path}: metadata lacks {missing}")
    sizes = layer_sizes(meta)
    for layer, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        for leaf, shape in (("kernel", (fan_in, fan_out)), ("bias", (fan_out,))):
            name = f"{dense_name(layer)}/{leaf}"
            if name not in arrays:
                raise PolicyFileError(f"{path}: missing array {name} (the file is incomplete)")
            if arrays[name].shape != shape:
                raise PolicyFileError(f"{path}: {name} has shape {arrays[name].shape}, expected {shape}")
    return arrays, meta


def layer_sizes(meta: dict) -> list:
    """The actor's widths, input to output, that a policy file's metadata describes (the last layer
    gives a mean and a log-std per action dim)."""
    return [int(meta["obs_size"]), *map(int, meta["hidden_sizes"]), 2 * int(meta["action_size"])]


def unflatten(flat: dict) -> dict:
    """'/'-joined names back to the nested dict flax's apply takes."""
    tree = {}
    for name, value in flat.items():
        node = tree
        *parents, leaf = name.split("/")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return tree


def decode_action(a, meta: dict, xp=np):
    """Squashed action in [-1, 1] -> robot units, exactly as LimoEnv decodes it (tests hold the two
    together): (duration s, V m/s, steering rad), or (V, steering) at the fixed duration."""
    if meta["fixed_duration"] is not None:
        return a
    d_min, d_max = meta["d_min"], meta["d_max"]
    duration = d_min + (a[..., 0:1] + 1.0) * 0.5 * (d_max - d_min)
    return xp.concatenate([duration, a[..., 1:]], axis=-1)


def encode_action(robot, meta: dict) -> np.ndarray:
    """Inverse of decode_action (robot units -> the env's [-1, 1] action), for running a deployed
    policy's output through LimoEnv."""
    robot = np.asarray(robot, np.float32)
    if meta["fixed_duration"] is not None:
        return robot
    d_min, d_max = meta["d_min"], meta["d_max"]
    a0 = (robot[..., 0:1] - d_min) / (0.5 * (d_max - d_min)) - 1.0
    return np.concatenate([a0, robot[..., 1:]], axis=-1).astype(np.float32)


def actor_of(meta: dict):
    """The training code's Actor of the shape a policy file's metadata describes."""
    from vtsrl.networks import Actor

    return Actor(tuple(meta["hidden_sizes"]), int(meta["action_size"]))


def reference_action(flat: dict, meta: dict):
    """-> obs (B, obs_size) -> robot-unit action, through the training code's own Actor."""
    import jax

    act = _reference_program(
        tuple(meta["hidden_sizes"]), int(meta["action_size"]), meta["fixed_duration"], meta["d_min"], meta["d_max"]
    )
    params = jax.tree.map(jax.numpy.asarray, unflatten(flat))
    return lambda obs: act(params, obs)


@functools.lru_cache(maxsize=8)
def _reference_program(hidden_sizes, action_size, fixed_duration, d_min, d_max):
    """Jitted once per network shape: params are an argument, not constants baked into the trace."""
    import jax

    from vtsrl.networks import Actor, deterministic_action

    actor = Actor(hidden_sizes, action_size)
    meta = {"fixed_duration": fixed_duration, "d_min": d_min, "d_max": d_max}

    @jax.jit
    def act(params, obs):
        mean, _ = actor.apply(params, obs)
        return decode_action(deterministic_action(mean), meta, xp=jax.numpy)

    return act
