"""The Limo's constants and the arc a robot holding its steering drives: plain math on any array
module (NumPy on the robot's side, jax.numpy in the env), so the robot's side needs no JAX."""

import math

import numpy as np

MASS_KG = 4.2
WHEELBASE_M = 0.204
GRAVITY = 9.81


def arc_end(x, y, theta, length, turn, xp=np):
    """The end (x, y) of an arc of constant curvature from (x, y) heading theta, of signed length
    `length`, turning by `turn`: `length * sinc(turn / 2)` along the mean heading theta + turn / 2
    (exact, and stable as turn -> 0)."""
    chord = length * xp.sinc(turn / (2.0 * math.pi))  # sinc(z) = sin(pi z) / (pi z)
    mid = theta + 0.5 * turn
    return x + chord * xp.cos(mid), y + chord * xp.sin(mid)
