"""The jitted training program: `make_learner(config)` -> init and run_chunk, pure functions.

One iteration steps every parallel env once, writes the transitions to the replay ring buffer,
runs G gradient updates and advances MOSEAC's scheduler; `run_chunk` scans iterations, so the
host sees only chunk boundaries. All state is one `TrainState` carry; `HParams` and the key are
inputs, so `jax.vmap` over them gives a sweep in one compiled program.

Many devices (`Config.devices`): the envs, their episode trackers and the replay buffer are split
over a one-axis mesh with `shard_map`; each device steps num_envs/n envs, keeps a replay ring of
capacity/n rows and samples batch_size/n of them, and the gradients are averaged over the devices
(`lax.pmean` in `sac.update`), so parameters, optimizer states, temperature, the scheduler (fed
every env's episodes through `all_gather`), key and counters stay identical on every device. On
one device nothing is wrapped: the program is the plain one.
"""

import functools
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from envs.limo import LimoEnv
from envs.limo.env import POSITION_SCALE
from vtsrl import demonstrations
from vtsrl.algorithms import env_config, learner_reward
from vtsrl.config import Config, HParams
from vtsrl.n_step import continues, following_rows, n_step_return
from vtsrl.networks import sample_action
from vtsrl.replay import (
    ReplayBuffer,
    Transition,
    add_batch,
    buffer_capacity,
    init_replay,
    sample,
    sample_index,
    sample_rows,
)
from vtsrl.sac import SAC, SACState, init_sac, make_sac, update
from vtsrl.scheduler import SchedulerState, init_scheduler, update_scheduler


@struct.dataclass
class EpisodeTracker:
    """Per-env running sums of the current training episode, for logging."""

    task_return: jnp.ndarray  # (num_envs,)
    steps: jnp.ndarray  # (num_envs,)
    line_steps: jnp.ndarray  # (num_envs,) steps that touched a line or a region


@struct.dataclass
class TrainState:
    sac: SACState
    replay: ReplayBuffer
    scheduler: SchedulerState
    env_state: object  # brax State, batched over envs
    episodes: EpisodeTracker
    demos: Transition  # the planner's clean drives (fixed rows; one dummy row when demo_fraction is 0)
    key: jnp.ndarray
    iteration: jnp.ndarray  # int32: iterations done (one step of every env each)
    updates: jnp.ndarray  # int32: gradient updates done


CHUNK_METRICS = (
    "episodes",
    "successes",
    "clean_successes",
    "episode_task_return",
    "episode_steps",
    "episode_time",
    "out_of_map",
    "line_steps",
    "task_reward",
    "shaped_reward",
    "duration",
)
UPDATE_METRICS = ("critic_loss", "actor_loss", "alpha_loss", "q_mean", "entropy", "alpha")


class Learner(NamedTuple):
    config: Config
    env: LimoEnv
    sac: SAC
    init: Callable  # (key, hp) -> TrainState
    run_chunk: Callable  # (state, hp, learn: static bool) -> (state, chunk metrics); not jitted
    warmup_iterations: int  # iterations of uniform random actions before learning
    total_iterations: int  # warmup + whole chunks covering config.total_steps
    draw_batch: Callable = None  # (state, key, hp) -> the batch one update would learn from (one device)
    devices: int = 1  # devices the envs and replay are split over
    mesh: Mesh | None = None  # the one-axis mesh (axis DEVICE_AXIS) when devices > 1


DEVICE_AXIS = "devices"


def resolve_devices(config: Config) -> int:
    """The number of devices a learner of `config` runs on: config.devices, or all when it is 0.

    With `jax.distributed.initialize()` called first, "all" spans every host's devices."""
    available = jax.device_count()
    n = config.devices or available
    if n > available:
        raise ValueError(
            f"config field 'devices' = {config.devices!r} is out of range; allowed: 0 (all) or "
            f"1..{available} (the devices JAX sees: {available} {jax.devices()[0].platform})"
        )
    if jax.process_count() > 1 and n != available:
        raise ValueError(
            f"config field 'devices' = {config.devices!r}: on several hosts ({jax.process_count()} "
            f"processes) allowed: 0 or {available} (every host's devices)"
        )
    for field in ("num_envs", "batch_size"):
        if getattr(config, field) % n:
            raise ValueError(
                f"config field {field!r} = {getattr(config, field)!r} does not divide over {n} devices; "
                f"allowed: a multiple of {n}, or set devices to a divisor of it (devices = 1: one device)"
            )
    return n


def state_specs() -> TrainState:
    """shard_map specs (pytree prefixes) of the carry: per-env state and replay rows split over the
    devices, everything else replicated."""
    split, same = P(DEVICE_AXIS), P()
    return TrainState(
        sac=same,
        replay=ReplayBuffer(data=split, insert_at=same, size=same),
        scheduler=same,
        env_state=split,
        episodes=split,
        demos=same,
        key=same,
        iteration=same,
        updates=same,
    )


def demonstration_rows(config: Config, env: LimoEnv) -> Transition:
    """The demonstration rows a learner of `config` mixes in: from config.demonstrations (checked to
    fit the env) or generated from the planner, seeded by config.seed; one zero row when unused."""

    if config.demo_fraction > 0 and config.demonstrations:
        return demonstrations.load(config.demonstrations, env)
    if config.demo_fraction > 0:
        rows = demonstrations.generate(
            env, demonstrations.seed_key(config.seed), config.demo_tasks_per_goal, config.demo_explore_share
        )
        if jax.tree.leaves(rows)[0].shape[0] == 0:
            raise ValueError("the planner finished no demonstration cleanly in this env; set demo_fraction to 0")
        return rows
    return jax.tree.map(lambda x: np.zeros((1,) + x.shape, np.float32), _example_row(env))


def _example_row(env: LimoEnv) -> Transition:
    z = jnp.zeros(())
    return Transition(
        obs=jnp.zeros((env.observation_size,)),
        action=jnp.zeros((env.action_size,)),
        reward=z,
        task_reward=z,
        duration=z,
        next_obs=jnp.zeros((env.observation_size,)),
        terminal=z,
        out_of_map=z,
        on_line=z,
        progress=z,
        charge=z,
    )


class Devices(NamedTuple):
    """The one place that knows about many devices: the collectives over the device axis, each the
    identity on one device (the plain program, unchanged), and the per-device sizes."""

    axis: str | None  # DEVICE_AXIS when the program runs under shard_map, else None
    local_n: int  # envs stepped on this device
    local_capacity: int  # replay rows kept on this device
    local_batch: int  # rows of each update's batch drawn on this device

    def key(self, key):
        """A key of this device's own (its envs' noise, its replay draws)."""
        return key if self.axis is None else jax.random.fold_in(key, jax.lax.axis_index(self.axis))

    def local_rows(self, x):
        """This device's rows of a (num_envs, ...) array drawn for all envs."""
        if self.axis is None:
            return x
        return jax.lax.dynamic_slice_in_dim(x, jax.lax.axis_index(self.axis) * self.local_n, self.local_n, 0)

    def all_envs(self, x):
        """(local_n, ...) per device -> (num_envs, ...) on every device, in env order."""
        return x if self.axis is None else jax.lax.all_gather(x, self.axis, tiled=True)

    def psum(self, tree):
        return tree if self.axis is None else jax.lax.psum(tree, self.axis)

    def pmean(self, tree):
        return tree if self.axis is None else jax.lax.pmean(tree, self.axis)


class Parts(NamedTuple):
    """What one iteration's steps need, fixed when the learner is made."""

    config: Config
    env: LimoEnv
    sac: SAC
    dev: Devices
    demo_rows: Transition  # NumPy; one zero row when demonstrations are unused
    demo_batch: int  # rows of each batch from the demonstrations (per device)
    online_batch: int  # rows of each batch from the replay buffer (per device)


def init_state(parts: Parts, key, hp: HParams) -> TrainState:
    config, env, dev = parts.config, parts.env, parts.dev
    n = config.num_envs
    k_sac, k_env, k_run = jax.random.split(key, 3)
    # every device draws all envs' starts and keeps its own: the same envs whatever the device count
    env_state = jax.vmap(env.reset)(dev.local_rows(jax.random.split(k_env, n)))
    zero_i = jnp.zeros((), jnp.int32)
    return TrainState(
        sac=init_sac(parts.sac, k_sac, env.observation_size, env.action_size, hp),
        replay=init_replay(_example_row(env), dev.local_capacity),
        # the scheduler is replicated, over all envs: it sees every episode as on one device
        scheduler=init_scheduler(n, config.k_update, hp.init_alpha_m),
        env_state=env_state,
        episodes=EpisodeTracker(
            task_return=jnp.zeros((dev.local_n,)), steps=jnp.zeros((dev.local_n,)), line_steps=jnp.zeros((dev.local_n,))
        ),
        demos=jax.tree.map(jnp.asarray, parts.demo_rows),
        key=k_run,
        iteration=zero_i,
        updates=zero_i,
    )


def draw_batch(parts: Parts, state: TrainState, replay: ReplayBuffer, key, hp: HParams) -> Transition:
    """online_batch replay rows and demo_batch demonstration rows, every row's reward computed now
    from its R_t, progress, charge and duration with the current scheduler, then a share of the
    whole batch relabeled with other goals."""
    config, dev = parts.config, parts.dev
    if config.n_step > 1:
        return draw_n_step_batch(parts, state, replay, key, hp)
    batch = sample(replay, dev.key(jax.random.fold_in(key, 0)), parts.online_batch)
    if parts.demo_batch:
        demos = sample_rows(state.demos, dev.key(jax.random.fold_in(key, 3)), parts.demo_batch)
        batch = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), batch, demos)
    return reward_and_relabel(parts, state, batch, key, hp)


def reward_and_relabel(parts: Parts, state: TrainState, batch: Transition, key, hp: HParams) -> Transition:
    """The batch's rewards computed with the current scheduler, then a share of it relabeled."""
    config = parts.config
    reward = learner_reward(config, batch.task_reward, batch.progress, batch.charge, batch.duration, state.scheduler,
                            hp, batch.terminal)  # fmt: skip
    batch = batch.replace(reward=reward)
    if config.relabel_fraction > 0:
        batch = relabel_goals(parts, batch, parts.dev.key(jax.random.fold_in(key, 2)), state.scheduler, hp)
    return batch


def draw_n_step_batch(parts: Parts, state: TrainState, replay: ReplayBuffer, key, hp: HParams) -> Transition:
    """draw_batch with Config.n_step: each drawn row with the n - 1 rows that follow it in its env
    (or its drive), every step rewarded and relabeled as a 1-step batch is (one goal per column),
    then summed into one n-step row (vtsrl.n_step)."""
    dev, n = parts.dev, parts.config.n_step
    index = sample_index(dev.key(jax.random.fold_in(key, 0)), parts.online_batch, replay.size)
    steps = following_rows(replay.data, index, dev.local_n, n)
    if parts.demo_batch:
        demo_count = jax.tree.leaves(state.demos)[0].shape[0]
        demo_index = sample_index(dev.key(jax.random.fold_in(key, 3)), parts.demo_batch, demo_count)
        demos = following_rows(state.demos, demo_index, 1, n)
        steps = jax.tree.map(lambda a, b: jnp.concatenate([a, b], axis=1), steps, demos)
    joined = continues(steps)  # before relabeling, which rewrites the goal in obs
    steps = jax.vmap(lambda batch: reward_and_relabel(parts, state, batch, key, hp))(steps)
    return n_step_return(steps, joined, hp.gamma)


def relabel_goals(parts: Parts, batch: Transition, key, scheduler, hp: HParams) -> Transition:
    """Give a share of the batch another of the env's goals, with the task reward recomputed exactly
    for it (it depends on positions and goal only) and the algorithm's shaping applied."""
    config, env, size = parts.config, parts.env, parts.dev.local_batch
    k_pick, k_goal = jax.random.split(key)
    pick = jax.random.uniform(k_pick, (size,)) < config.relabel_fraction
    if env.config.maps:
        # A row's goal must come from its own map; the row names its goal by position only, so it is
        # found among every map's goals (the nearest: it is one of them exactly).
        goals = jnp.asarray(env.goals)
        gap = jnp.sum((batch.obs[:, None, 2:4] * POSITION_SCALE - goals[None]) ** 2, axis=-1)
        own = jnp.argmin(gap, axis=1)
        goal_index = jax.vmap(env.same_map_goal)(own, jax.random.uniform(k_goal, (size,)))
    else:
        goal_index = jax.random.randint(k_goal, (size,), 0, env.num_goals)
    p0 = batch.obs[:, 0:2] * POSITION_SCALE
    p1 = batch.next_obs[:, 0:2] * POSITION_SCALE
    task_reward, terminated, progress = jax.vmap(env.relabeled_task_reward)(
        p0, p1, goal_index, batch.out_of_map > 0, batch.on_line > 0
    )
    reward = learner_reward(
        config, task_reward, progress, batch.charge, batch.duration, scheduler, hp, terminated.astype(jnp.float32)
    )
    goal_obs = jnp.asarray(env.goals)[goal_index] / POSITION_SCALE
    swap = lambda new, old: jnp.where(pick[:, None], new, old)
    return batch.replace(
        obs=batch.obs.at[:, 2:4].set(swap(goal_obs, batch.obs[:, 2:4])),
        next_obs=batch.next_obs.at[:, 2:4].set(swap(goal_obs, batch.next_obs[:, 2:4])),
        reward=jnp.where(pick, reward, batch.reward),
        task_reward=jnp.where(pick, task_reward, batch.task_reward),
        progress=jnp.where(pick, progress, batch.progress),
        terminal=jnp.where(pick, terminated.astype(jnp.float32), batch.terminal),
    )


def act(parts: Parts, state: TrainState, key, learn: bool):
    """Every env's action: the policy's sample, or uniform in warmup (drawn for all envs, so the
    warmup is the same whatever the device count)."""
    if learn:
        mean, log_std = parts.sac.actor.apply(state.sac.actor_params, state.env_state.obs)
        return sample_action(parts.dev.key(key), mean, log_std)[0]
    n, size = parts.config.num_envs, parts.env.action_size
    return parts.dev.local_rows(jax.random.uniform(key, (n, size), minval=-1.0, maxval=1.0))


def store(parts: Parts, state: TrainState, action, env_state, hp: HParams):
    """The envs' step into the replay ring: -> (replay, the learner's reward of each env's step)."""
    m = env_state.metrics
    reward = learner_reward(parts.config, env_state.reward, m["progress"], m["charge"], m["duration"], state.scheduler,
                            hp, env_state.info["terminated"])  # fmt: skip
    row = Transition(
        obs=state.env_state.obs,
        action=action,
        reward=reward,
        task_reward=env_state.reward,
        duration=m["duration"],
        next_obs=env_state.info["final_obs"],
        terminal=env_state.info["terminated"],
        out_of_map=m["out_of_map"],
        on_line=jnp.maximum(m["in_region"], m["crossed_line"]),
        progress=m["progress"],
        charge=m["charge"],
    )
    return add_batch(state.replay, row), reward


def learn_from(parts: Parts, state: TrainState, replay: ReplayBuffer, key, hp: HParams):
    """updates_per_iteration gradient updates, each on a batch of its own: -> (SAC state, the
    updates' mean metrics)."""

    def one_update(s, k):
        batch = draw_batch(parts, state, replay, k, hp)
        return update(parts.sac, s, batch, parts.dev.key(jax.random.fold_in(k, 1)), hp, axis_name=parts.dev.axis)

    sac_state, per_update = jax.lax.scan(
        one_update, state.sac, jax.random.split(key, parts.config.updates_per_iteration)
    )
    return sac_state, jax.tree.map(jnp.mean, per_update)


def track(parts: Parts, state: TrainState, env_state, reward, hp: HParams):
    """MOSEAC's scheduler (fed every env's rewards and episode ends) and the episode trackers: ->
    (scheduler, trackers, this iteration's summed metrics)."""
    config, dev, m = parts.config, parts.dev, env_state.metrics
    task_reward, done = env_state.reward, env_state.done > 0
    scheduler = state.scheduler
    if config.algo == "moseac":
        scheduler = update_scheduler(scheduler, dev.all_envs(reward), dev.all_envs(done), config.k_update, hp.psi,
                                     hp.alpha_max)  # fmt: skip
    task_return = state.episodes.task_return + task_reward
    steps = state.episodes.steps + 1.0
    line_steps = state.episodes.line_steps + jnp.maximum(m["in_region"], m["crossed_line"])
    f = done.astype(jnp.float32)
    metrics = {
        "episodes": jnp.sum(f),
        "successes": jnp.sum(m["success"]),
        "clean_successes": jnp.sum(m["success"] * (line_steps == 0)),
        "episode_task_return": jnp.sum(f * task_return),
        "episode_steps": jnp.sum(f * steps),
        "episode_time": jnp.sum(f * m["episode_time"]),
        "out_of_map": jnp.sum(m["out_of_map"]),
        "line_steps": jnp.sum(jnp.maximum(m["in_region"], m["crossed_line"])),
        "task_reward": jnp.sum(task_reward),
        "shaped_reward": jnp.sum(reward),
        "duration": jnp.sum(m["duration"]),
    }
    episodes = EpisodeTracker(
        task_return=jnp.where(done, 0.0, task_return),
        steps=jnp.where(done, 0.0, steps),
        line_steps=jnp.where(done, 0.0, line_steps),
    )
    return scheduler, episodes, metrics


def iteration(parts: Parts, state: TrainState, hp: HParams, learn: bool):
    """One step of every env: act, store, learn (G updates), track."""
    key, k_act, k_upd = jax.random.split(state.key, 3)
    action = act(parts, state, k_act, learn)
    env_state = jax.vmap(parts.env.step)(state.env_state, action)
    replay, reward = store(parts, state, action, env_state, hp)
    sac_state, update_metrics = state.sac, {name: jnp.zeros(()) for name in UPDATE_METRICS}
    if learn:
        sac_state, update_metrics = learn_from(parts, state, replay, k_upd, hp)
    scheduler, episodes, metrics = track(parts, state, env_state, reward, hp)
    new_state = state.replace(
        sac=sac_state,
        replay=replay,
        scheduler=scheduler,
        env_state=env_state,
        episodes=episodes,
        key=key,
        iteration=state.iteration + 1,
        updates=state.updates + (parts.config.updates_per_iteration if learn else 0),
    )
    return new_state, {**metrics, **update_metrics}


def run_chunk(parts: Parts, state: TrainState, hp: HParams, learn: bool = True, iterations: int | None = None):
    """Scan `iterations` (default chunk_iterations) iterations; metrics summed (losses averaged)."""
    length = iterations or parts.config.chunk_iterations
    state, per_iteration = jax.lax.scan(lambda s, _: iteration(parts, s, hp, learn), state, None, length=length)
    sums = parts.dev.psum({k: jnp.sum(v) for k, v in per_iteration.items() if k not in UPDATE_METRICS})
    means = parts.dev.pmean({k: jnp.mean(per_iteration[k]) for k in UPDATE_METRICS})
    return state, {**sums, **means, "iterations": jnp.asarray(length, jnp.float32)}


def on_mesh(parts: Parts, devices: int):
    """(init, run_chunk, mesh): on one device the plain functions; on several, each under shard_map
    over a one-axis mesh, the carry split by state_specs()."""
    init = functools.partial(init_state, parts)
    chunk = functools.partial(run_chunk, parts)
    if devices == 1:
        return init, chunk, None
    mesh = Mesh(np.asarray(jax.devices()[:devices]), (DEVICE_AXIS,))
    specs = state_specs()
    # check_vma=False: no implicit psum of gradients (the update averages them itself); the replicated
    # outputs are identical by construction, which tests/vtsrl/test_multidevice.py checks.
    init = jax.shard_map(init, mesh=mesh, in_specs=(P(), P()), out_specs=specs, check_vma=False)

    def sharded_chunk(state: TrainState, hp: HParams, learn: bool = True, iterations: int | None = None):
        body = lambda s, h: chunk(s, h, learn, iterations)
        return jax.shard_map(body, mesh=mesh, in_specs=(specs, P()), out_specs=(specs, P()), check_vma=False)(state, hp)

    return init, sharded_chunk, mesh


def make_learner(config: Config, env: LimoEnv | None = None) -> Learner:
    env = env or LimoEnv(env_config(config))
    if env.action_size != config.action_size:
        raise ValueError(f"env takes {env.action_size} action dims, algo {config.algo!r} needs {config.action_size}")
    n, devices = config.num_envs, resolve_devices(config)
    # Per device: envs, replay rows and batch rows (all of them on one device). The capacity is a
    # multiple of num_envs, so capacity / devices is a multiple of local_n.
    capacity = buffer_capacity(config.buffer_capacity, n)
    dev = Devices(DEVICE_AXIS if devices > 1 else None, n // devices, capacity // devices, config.batch_size // devices)
    demo_batch = int(round(config.demo_fraction * dev.local_batch))
    demo_rows = jax.tree.map(np.asarray, demonstration_rows(config, env))
    parts = Parts(config, env, make_sac(config), dev, demo_rows, demo_batch, dev.local_batch - demo_batch)
    init, chunk, mesh = on_mesh(parts, devices)
    warmup = max(math.ceil(config.random_steps / n), math.ceil(config.batch_size / n))
    # Rounded up to whole chunks, so every chunk runs the one compiled program.
    chunks = math.ceil(max(0, math.ceil(config.total_steps / n) - warmup) / config.chunk_iterations)
    return Learner(
        config=config,
        env=env,
        sac=parts.sac,
        init=init,
        run_chunk=chunk,
        warmup_iterations=warmup,
        total_iterations=warmup + chunks * config.chunk_iterations,
        draw_batch=lambda state, key, hp: draw_batch(parts, state, state.replay, key, hp),
        devices=devices,
        mesh=mesh,
    )


def jit_chunk(learner: Learner, learn: bool = True, iterations: int | None = None):
    """`learner.run_chunk` compiled as training runs it: donated its carry, so the replay buffer is
    written in place rather than copied whole on every call (a copy that grows with its capacity).
    The carry passed in is gone once the call starts; keep only the one it returns."""
    return jax.jit(functools.partial(learner.run_chunk, learn=learn, iterations=iterations), donate_argnums=0)


def summarize_chunk(metrics: dict, num_envs: int) -> dict:
    """Host-side means of one chunk's summed metrics (numbers a person reads in logs)."""
    m = {k: float(v) for k, v in metrics.items()}
    episodes = max(m["episodes"], 1.0)
    env_steps = m["iterations"] * num_envs
    out = {
        "episodes": m["episodes"],
        "train_clean_success": m["clean_successes"] / episodes if m["episodes"] else float("nan"),
        "train_success": m["successes"] / episodes if m["episodes"] else float("nan"),
        "train_return": m["episode_task_return"] / episodes if m["episodes"] else float("nan"),
        "train_episode_steps": m["episode_steps"] / episodes if m["episodes"] else float("nan"),
        "mean_duration": m["duration"] / env_steps,
        "mean_task_reward": m["task_reward"] / env_steps,
        "mean_shaped_reward": m["shaped_reward"] / env_steps,
        "line_step_fraction": m["line_steps"] / env_steps,
    }
    out.update({k: m[k] for k in UPDATE_METRICS})
    return out
