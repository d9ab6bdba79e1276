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


def learner_reward(config: Config, task_reward, progress, charge, duration, scheduler: SchedulerState,
                   hp: HParams):
    """What the learner optimises: the algorithm's reward of R_t plus progress_shaping * (d_prev - d)
    and, with charges="flat", the line/boundary charge taken out of R_t and paid as it is.

    Both sit outside the duration factor: a meter driven pays the same in one long step or many
    short ones, and a long step across a line costs as much as a short one (under the paper's
    D_min/D a 0.5 s step pays 1/25 of the -30). MOSEAC's alpha_m, D_min/D and alpha_eps still act
    on the rest of R_t (the goal's +500) and on every step."""
    extra = hp.progress_shaping * progress
    if config.charges == "flat":
        task_reward, extra = task_reward - charge, extra + charge
    return shaped_reward(config, task_reward, duration, scheduler, hp) + extra


def env_config(config: Config, **overrides) -> LimoConfig:
    """The LimoConfig an algorithm trains on: fixed-rate SAC gets 2 action dims at 1/hz seconds."""
    from envs.limo.env import DEFAULT_DYNAMICS

    values = dict(
        dynamics=DEFAULT_DYNAMICS if config.dynamics == "default" else config.dynamics,
        fixed_duration=config.fixed_duration, d_min=config.d_min, d_max=config.d_max,
        max_steps=config.max_episode_steps, progress=config.progress, progress_scale=config.progress_scale,
        distance=config.distance, geodesic_clearance=config.geodesic_clearance,
        start_heading=config.start_heading, line_crossing=config.line_crossing, line_check=config.line_check,
        random_start_fraction=config.random_start_fraction)
    values.update(overrides)
    return LimoConfig(**values)
