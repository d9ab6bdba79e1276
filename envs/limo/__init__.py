"""The Limo environment: map, geometry, kinematics, dynamics models and the brax env."""

from envs.limo.env import OBS_SIZE, LimoConfig, LimoEnv, LimoState

__all__ = ["LimoEnv", "LimoConfig", "LimoState", "OBS_SIZE"]
