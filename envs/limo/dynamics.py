"""Dynamics models: window of recent inputs -> (mu_k, P) for the Ackermann step.

Every model sees the same thing: the last HISTORY_LEN steps' inputs, each row
(X, Y, V, theta, dt, V_target, delta), oldest first, the last row being the step about to be taken,
plus a boolean mask of which rows are real. Right after a reset only the last row is real and the
others are zero (the mask says so); the model must not read meaning into zero rows.
"""

import os
from typing import Callable, Protocol

import jax.numpy as jnp

HISTORY_LEN = 10
INPUT_FEATURES = ("X", "Y", "V", "theta", "dt", "V_target", "delta")
NUM_INPUT_FEATURES = len(INPUT_FEATURES)


class DynamicsModel(Protocol):
    """A pure function of one window; the env vmaps it over environments."""

    name: str

    def __call__(self, window: jnp.ndarray, valid: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        """window (HISTORY_LEN, 7), valid (HISTORY_LEN,) bool -> (mu_k, P), scalars."""
        ...


class KinematicDynamics:
    """The nominal model: no friction, no power term, so V_new = V_target exactly."""

    name = "kinematic"

    def __call__(self, window, valid):
        del valid
        zero = jnp.zeros((), window.dtype)
        return zero, zero


# Named models beyond "kinematic" register a loader here (the Transformer, the MLP surrogate),
# so the env can be built from a string without importing every model.
_REGISTRY: dict[str, Callable[[], DynamicsModel]] = {"kinematic": KinematicDynamics}
# Reads a checkpoint path into a model; registered by envs.limo.dynamics_models.
_PATH_LOADER: list[Callable[[str], DynamicsModel]] = []


def register_dynamics(name: str, loader: Callable[[], DynamicsModel]) -> None:
    _REGISTRY[name] = loader


def register_path_loader(loader: Callable[[str], DynamicsModel]) -> None:
    _PATH_LOADER[:] = [loader]


def available_dynamics() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def make_dynamics(spec) -> DynamicsModel:
    """A name from the registry, a path to a checkpoint (handled by registered loaders), or a model."""
    if isinstance(spec, os.PathLike):
        spec = os.fspath(spec)
    if not isinstance(spec, str):
        return spec
    if spec in _REGISTRY:
        return _REGISTRY[spec]()
    if _PATH_LOADER and os.path.exists(spec):
        return _PATH_LOADER[0](spec)
    raise ValueError(
        f"dynamics={spec!r} is not known; allowed values: {', '.join(available_dynamics())}, "
        "a path to a dynamics checkpoint, or a DynamicsModel instance"
    )
