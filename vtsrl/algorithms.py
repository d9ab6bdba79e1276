"""SAC, SEAC and MOSEAC differ only here: the action space and the reward computed from the env's
task reward R_t and step duration D. The learner is shared.
"""

from envs.limo import LimoConfig
from vtsrl.config import Config, HParams
from vtsrl.scheduler import SchedulerState


def shaped_reward(config: Config, task_reward, duration, scheduler: SchedulerState, hp: HParams):
    if config.algo == "sac":
        return task_reward
    if config.algo == "seac":
        return hp.alpha_task * task_reward - hp.seac_alpha_eps - hp.alpha_tau * duration
    # moseac: R = alpha_m R_t R_tau - alpha_eps with R_tau = D_min / D
    return scheduler.alpha_m * task_reward * (config.d_min / duration) - scheduler.alpha_eps


def learner_reward(config: Config, task_reward, progress, duration, scheduler: SchedulerState, hp: HParams):
    """What the learner optimises: the algorithm's reward plus progress_shaping * (d_prev - d).
    The shaping sits outside the duration factor, so driving a meter pays the same in one long step
    or many short ones, and MOSEAC's D_min/D and alpha_eps keep their meaning on R_t."""
    return shaped_reward(config, task_reward, duration, scheduler, hp) + hp.progress_shaping * progress


def env_config(config: Config, **overrides) -> LimoConfig:
    """The LimoConfig an algorithm trains on: fixed-rate SAC gets 2 action dims at 1/hz seconds."""
    from envs.limo.env import DEFAULT_DYNAMICS

    values = dict(
        dynamics=DEFAULT_DYNAMICS if config.dynamics == "default" else config.dynamics,
        fixed_duration=config.fixed_duration, d_min=config.d_min, d_max=config.d_max,
        max_steps=config.max_episode_steps, progress=config.progress, progress_scale=config.progress_scale,
        distance=config.distance,
        start_heading=config.start_heading, random_start_fraction=config.random_start_fraction)
    values.update(overrides)
    return LimoConfig(**values)
