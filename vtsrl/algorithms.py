"""SAC, SEAC and MOSEAC differ only here: the action space and the reward computed from the env's
task reward R_t and step duration D. The learner is shared.
"""

import dataclasses

import jax.numpy as jnp

from envs.limo import LimoConfig
from envs.limo.config import DEFAULT_DYNAMICS
from vtsrl.config import CONFIG_NAMES, Config, HParams
from vtsrl.scheduler import SchedulerState


def shaped_reward(config: Config, task_reward, duration, scheduler: SchedulerState, hp: HParams):
    if config.algo == "sac":
        return task_reward
    if config.algo == "seac":
        return hp.alpha_task * task_reward - hp.seac_alpha_eps - hp.alpha_tau * duration
    # moseac: R = alpha_m R_t R_tau - alpha_eps with R_tau = D_min / D
    return scheduler.alpha_m * task_reward * (config.d_min / duration) - scheduler.alpha_eps


def goal_part(task_reward, charge, terminal):
    """The goal's reward inside R_t: a terminal step without a charge is a success, whose R_t is the
    goal reward alone (leaving the map and a terminating line step both carry a charge)."""
    return jnp.where((terminal > 0) & (charge == 0), task_reward, 0.0)


def learner_reward(
    config: Config, task_reward, progress, charge, duration, scheduler: SchedulerState, hp: HParams, terminal=None
):
    """What the learner optimises: the algorithm's reward of R_t plus progress_shaping * (d_prev - d);
    with charges="flat", the line/boundary charge taken out of R_t and paid as it is; with
    goal_reward="unscaled", MOSEAC's goal reward alpha_m * 500 without the D_min/D factor (then
    `terminal` is needed to find it).

    Progress and flat charges sit outside the duration factor: a meter driven pays the same in one
    long step or many short ones, and a long step across a line costs as much as a short one (under
    the paper's D_min/D a 0.5 s step pays 1/25 of the -30). Under D_min/D the goal's +500 pays 25
    times more after a 0.02 s final step than after a 0.5 s one, so a MOSEAC policy learns to creep
    into the goal in the shortest steps; unscaled, the last step's length does not matter. MOSEAC's
    alpha_m, D_min/D and alpha_eps still act on the rest of R_t and on every step."""
    extra = hp.progress_shaping * progress
    if config.algo == "moseac" and config.goal_reward == "unscaled":
        if terminal is None:
            raise ValueError("learner_reward with goal_reward='unscaled' needs the step's terminal flag")
        goal = goal_part(task_reward, charge, terminal)
        task_reward, extra = task_reward - goal, extra + scheduler.alpha_m * goal
    if config.charges == "flat":
        task_reward, extra = task_reward - charge, extra + charge
    return shaped_reward(config, task_reward, duration, scheduler, hp) + extra


def env_config(config: Config, **overrides) -> LimoConfig:
    """The LimoConfig an algorithm trains on: fixed-rate SAC gets 2 action dims at 1/hz seconds."""

    # every setting Config takes from LimoConfig is copied (under Config's name for it); dynamics and
    # fixed_duration are named for the user there and resolved here
    config_fields = {f.name for f in dataclasses.fields(Config)}
    values = {
        f.name: getattr(config, CONFIG_NAMES.get(f.name, f.name))
        for f in dataclasses.fields(LimoConfig)
        if CONFIG_NAMES.get(f.name, f.name) in config_fields
    }
    values.update(
        dynamics=DEFAULT_DYNAMICS if config.dynamics == "default" else config.dynamics,
        fixed_duration=config.fixed_duration,
    )
    values.update(overrides)
    return LimoConfig(**values)
