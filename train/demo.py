"""A rollout of a scripted or random policy on LimoEnv, drawn to a PNG (`python -m train demo`)."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from envs.limo import LimoEnv
from envs.limo.env import NUM_RAYS, POSITION_SCALE
from envs.limo.render import render_rollout

SCRIPTED_SPEED = 0.5  # m/s
SCRIPTED_DURATION = 0.1  # s
STEERING_GAIN = 1.5  # rad of steering per rad of heading error
MAX_STEERING = 0.6  # rad


def scripted_action(obs, env: LimoEnv):
    """Steer toward the goal in proportion to the heading error, at a moderate constant speed."""
    position, goal = obs[0:2] * POSITION_SCALE, obs[2:4] * POSITION_SCALE
    heading = obs[5] * math.pi
    bearing = jnp.arctan2(goal[1] - position[1], goal[0] - position[0])
    error = jnp.mod(bearing - heading + math.pi, 2 * math.pi) - math.pi
    steering = jnp.clip(STEERING_GAIN * error, -MAX_STEERING, MAX_STEERING)
    if env.action_size == 2:  # fixed-rate variant: no duration to choose
        return jnp.stack([SCRIPTED_SPEED, steering]).astype(jnp.float32)
    cfg = env.config
    duration = 2.0 * (SCRIPTED_DURATION - cfg.d_min) / (cfg.d_max - cfg.d_min) - 1.0
    return jnp.stack([duration, SCRIPTED_SPEED, steering]).astype(jnp.float32)


def rollout(env: LimoEnv, key, policy: str, steps: int):
    """Jitted reset + lax.scan of `steps` steps. Returns per-step arrays; the host cuts them at the
    first done (with auto_reset=False the env would keep stepping the finished episode)."""
    if policy not in ("scripted", "random"):
        raise ValueError(f"policy={policy!r}; allowed: 'scripted', 'random'")
    reset_key, policy_key = jax.random.split(key)

    @jax.jit
    def run(reset_key, policy_key):
        state = env.reset(reset_key)

        def body(state, step_key):
            if policy == "scripted":
                a = scripted_action(state.obs, env)
            else:
                a = jax.random.uniform(step_key, (env.action_size,), minval=-1.0, maxval=1.0)
            state = env.step(state, a)
            record = dict(obs=state.info["final_obs"], reward=state.reward, done=state.done,
                          success=state.metrics["success"], out_of_map=state.metrics["out_of_map"])
            return state, record

        _, records = jax.lax.scan(body, state, jax.random.split(policy_key, steps))
        return state.obs, records

    first_obs, records = run(reset_key, policy_key)
    return np.asarray(first_obs), jax.tree.map(np.asarray, records)


def run_demo(out_path="runs/demo.png", seed: int = 0, policy: str = "scripted", steps: int = 500) -> str:
    """Roll out one episode (at most `steps` steps) and draw it; returns the PNG's path."""
    env = LimoEnv(auto_reset=False)  # episodes end at the env's 500 steps, or earlier at `steps`
    first_obs, records = rollout(env, jax.random.PRNGKey(seed), policy, steps)
    done_at = np.flatnonzero(records["done"] > 0)
    length = int(done_at[0]) + 1 if len(done_at) else steps
    obs = records["obs"][:length]
    trajectory = np.concatenate([first_obs[None, 0:2], obs[:, 0:2]]) * POSITION_SCALE
    goal = first_obs[2:4] * POSITION_SCALE
    last = obs[-1]
    if records["success"][length - 1]:
        outcome = "reached the goal"
    elif records["out_of_map"][length - 1]:
        outcome = "left the map"
    else:
        outcome = "time limit"
    title = (f"{policy} policy, seed {seed}: {length} steps, {outcome}, "
             f"return {records['reward'][:length].sum():.1f}")
    return render_rollout(out_path, trajectory, goal, lidar_origin=last[0:2] * POSITION_SCALE,
                          lidar_points=last[9:9 + 2 * NUM_RAYS].reshape(NUM_RAYS, 2) * POSITION_SCALE,
                          goals=env.goals, goal_radius=env.config.goal_radius, title=title)
