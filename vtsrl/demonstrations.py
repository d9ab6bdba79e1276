"""Demonstrations: the map-aware planner's clean drives, run through `env.step`, as replay rows.

Each row stores what the learner's reward is computed from (R_t, progress, charge, duration), not
the reward itself: MOSEAC's alpha_m and alpha_eps move during training, so the learner computes
the algorithm's reward when a batch is drawn, for demonstration and online rows alike. Only tasks
the planner finished cleanly are kept. Starts: the paper's start and, for `explore_share` of the
tasks, anywhere in free space (the env's exploring starts), for every goal, at the env's own rate
(fixed-rate SAC gets fixed-rate drives).

A set saved to a file records the env it fits (goals, action size, fixed duration, d_min, d_max);
`check_fits` refuses one that does not fit, naming the field.
"""

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs.limo import LimoEnv
from vtsrl.evaluation import evaluation_env, start_tasks, step_tasks, task_outcomes, task_results
from vtsrl.files import atomic_write
from vtsrl.planner import make_planner
from vtsrl.replay import Transition


class DemonstrationError(ValueError):
    """A demonstration file that is missing, unreadable or made for another env."""


DRIVE_STEPS = 500  # step limit of a demonstration drive


def seed_key(seed: int):
    """The key a run of `seed` generates its demonstrations from (apart from its training keys)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), 0x64656D6F)


def env_signature(env: LimoEnv) -> dict:
    """What a demonstration set must share with the env it is used in."""
    c = env.config
    return {
        "goals": np.round(env.goals.astype(np.float64), 6).tolist(),
        "action_size": env.action_size,
        "fixed_duration": c.fixed_duration,
        "d_min": c.d_min,
        "d_max": c.d_max,
    }


def check_fits(signature: dict, env: LimoEnv) -> None:
    want = env_signature(env)
    for field, value in want.items():
        got = signature.get(field)
        same = (
            np.allclose(got, value)
            if field == "goals" and got is not None and np.shape(got) == np.shape(value)
            else got == value
        )
        if not same:
            raise DemonstrationError(
                f"demonstrations field {field!r} = {got!r} does not fit this env; allowed: {value!r}"
            )


def generate(env: LimoEnv, key, tasks_per_goal: int = 32, explore_share: float = 0.5) -> Transition:
    """Rows (numpy, one per step) of the planner's clean drives: tasks_per_goal tasks for every goal,
    each judged clean by the evaluation's rules (task_outcomes: chord and arc)."""
    # The drives may outlast a short training episode: a transition does not depend on the time
    # limit (truncation is not terminal), so the demonstrations get the paper's 500 steps.
    horizon = max(env.config.max_steps, DRIVE_STEPS)
    # judged as training judges: a drive within the clearance of a line is not taught as clean
    demo_env = LimoEnv(
        dataclasses.replace(
            evaluation_env(env).config,
            random_start_fraction=explore_share,
            max_steps=horizon,
            line_clearance=env.config.line_clearance,
        )
    )
    planner = make_planner(env)
    goals = jnp.repeat(jnp.arange(env.num_goals, dtype=jnp.int32), tasks_per_goal)
    n = goals.shape[0]

    def drive(key, goals):  # goals as an argument: a constant would be folded into the program at compile time
        tasks = start_tasks(demo_env, jax.random.split(key, n), goals)
        example = _row(tasks.state, tasks.state, jnp.zeros((n, env.action_size)))
        store = jax.tree.map(lambda x: jnp.zeros((horizon,) + x.shape, x.dtype), example)
        driving = jnp.zeros((horizon, n), bool)  # (step, task): the task had not ended before this step

        def body(carry):
            tasks, store, driving, t = carry
            action = planner(None, tasks.state)
            advanced, nxt = step_tasks(demo_env, tasks, action)
            store = jax.tree.map(lambda s, x: s.at[t].set(x), store, _row(tasks.state, nxt, action))
            return advanced, store, driving.at[t].set(~tasks.ended), t + 1

        def running(carry):
            return jnp.any(~carry[0].ended) & (carry[3] < horizon)

        tasks, store, driving, _ = jax.lax.while_loop(running, body, (tasks, store, driving, jnp.zeros((), jnp.int32)))
        return store, driving, task_results(tasks, goals)

    store, driving, results = jax.device_get(jax.jit(drive)(key, goals))
    clean = task_outcomes(results)["clean"]
    keep = np.swapaxes(np.asarray(driving), 0, 1) & clean[:, None]  # (task, step)
    return jax.tree.map(lambda x: np.swapaxes(np.asarray(x), 0, 1)[keep], store)  # each drive's rows in order


def _row(state, nxt, action) -> Transition:
    m = nxt.metrics
    return Transition(
        obs=state.obs,
        action=action,
        reward=jnp.zeros_like(nxt.reward),
        task_reward=nxt.reward,
        duration=m["duration"],
        next_obs=nxt.info["final_obs"],
        terminal=nxt.info["terminated"],
        out_of_map=m["out_of_map"],
        on_line=jnp.maximum(m["in_region"], m["crossed_line"]),
        progress=m["progress"],
        charge=m["charge"],
    )


def save(path: Path, rows: Transition, env: LimoEnv) -> None:
    path = Path(path)
    fields = {f.name: np.asarray(getattr(rows, f.name)) for f in dataclasses.fields(rows)}
    signature = np.asarray(json.dumps(env_signature(env)))
    atomic_write(path, lambda tmp: np.savez(tmp, __signature__=signature, **fields), ".npz")


def load(path: Path, env: LimoEnv) -> Transition:
    if not Path(path).is_file():
        raise DemonstrationError(
            f"config field 'demonstrations' = {str(path)!r}: no such file; make one with "
            "`python -m train demos --out FILE`, or leave it empty to generate them at start"
        )
    with np.load(Path(path)) as f:
        if "__signature__" not in f.files:
            raise DemonstrationError(
                f"{path}: not a demonstration set (no signature); make one with `python -m train demos --out FILE`"
            )
        check_fits(json.loads(str(f["__signature__"])), env)
        names = [field.name for field in dataclasses.fields(Transition)]
        missing = [n for n in names if n not in f.files]
        if missing:
            raise DemonstrationError(f"{path}: demonstration rows lack field(s) {missing}; needed: {names}")
        return Transition(**{n: f[n] for n in names})
