"""The Limo environment: map, geometry, kinematics, dynamics models and the brax env.

The env (`from envs.limo import LimoEnv`) is loaded on first use: the robot's side (the controller,
the ROS nodes) reads the map from `envs.limo.arena` and `envs.limo.map_data` with NumPy alone,
without importing JAX and brax.
"""

__all__ = ["LimoEnv", "LimoConfig", "LimoState", "OBS_SIZE"]


def __getattr__(name):
    if name in __all__:
        from envs.limo import env

        return getattr(env, name)
    raise AttributeError(f"module 'envs.limo' has no attribute {name!r}")
