"""The Limo environment: map, geometry, kinematics, dynamics models and the brax env."""

from envs.limo import dynamics_models  # noqa: F401  registers "transformer", "mlp" and checkpoint paths
from envs.limo.env import OBS_SIZE, LimoConfig, LimoEnv, LimoState

__all__ = ["LimoEnv", "LimoConfig", "LimoState", "OBS_SIZE"]
