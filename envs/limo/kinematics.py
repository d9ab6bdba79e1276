"""The Ackermann step of the MOSEAC paper (Definition def:ackerman_model), with a tracked heading.

The original feeds the previous steering command in as theta; here theta is state, integrated from
the yaw rate V/L * tan(delta), as docs/reference.md gives it.
"""

import jax.numpy as jnp
from flax import struct

MASS_KG = 4.2
WHEELBASE_M = 0.204
GRAVITY = 9.81


@struct.dataclass
class Pose:
    x: jnp.ndarray
    y: jnp.ndarray
    v: jnp.ndarray  # linear velocity, m/s
    theta: jnp.ndarray  # heading, rad (not wrapped; observations wrap it)


def ackermann_step(pose: Pose, dt, v_target, delta, mu_k, power) -> Pose:
    """One control period of duration dt with friction mu_k and power factor P from the dynamics model."""
    a_net = power / MASS_KG + (v_target - pose.v) / dt - mu_k * GRAVITY
    v_new = pose.v + a_net * dt
    theta_new = pose.theta + (v_new / WHEELBASE_M) * jnp.tan(delta) * dt
    return Pose(
        x=pose.x + v_new * jnp.cos(theta_new) * dt,
        y=pose.y + v_new * jnp.sin(theta_new) * dt,
        v=v_new,
        theta=theta_new,
    )
