"""The Ackermann step of the MOSEAC paper (Definition def:ackerman_model), with a tracked heading,
integrated along the arc the robot drives.

The original feeds the previous steering command in as theta; here theta is state, integrated from
the yaw rate V/L * tan(delta), as docs/reference.md gives it. The paper's update moves the robot by
V_new * dt along its *end* heading (one Euler step); a robot holding (V, delta) drives an arc of
constant curvature tan(delta) / L, and over a 0.5 s hold the two endpoints lie up to 0.3 m apart.
Here the pose moves along that arc: arc length V_new * dt, turn V_new * dt * tan(delta) / L, end
point on the chord at the mean heading. V_new is therefore the mean speed over the hold, which is
what a recording's speed column and the robot's observation hold too (`vtsrl.controller.hold_speed`).
"""

import jax.numpy as jnp
from flax import struct

from envs.limo.arc import GRAVITY, MASS_KG, WHEELBASE_M, arc_end

__all__ = ["GRAVITY", "MASS_KG", "WHEELBASE_M", "Pose", "ackermann_step", "arc_end"]


@struct.dataclass
class Pose:
    x: jnp.ndarray
    y: jnp.ndarray
    v: jnp.ndarray  # mean speed over the last hold, m/s
    theta: jnp.ndarray  # heading, rad (not wrapped; observations wrap it)


def ackermann_step(pose: Pose, dt, v_target, delta, mu_k, power) -> Pose:
    """One control period of duration dt with friction mu_k and power factor P from the dynamics model."""
    a_net = power / MASS_KG + (v_target - pose.v) / dt - mu_k * GRAVITY
    v_new = pose.v + a_net * dt
    length = v_new * dt
    turn = length / WHEELBASE_M * jnp.tan(delta)
    x, y = arc_end(pose.x, pose.y, pose.theta, length, turn, xp=jnp)
    return Pose(x=x, y=y, v=v_new, theta=pose.theta + turn)
