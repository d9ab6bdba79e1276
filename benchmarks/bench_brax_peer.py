"""The peer, side by side: brax's own SAC trainer and ours on the same LimoEnv task and budget.

    python -m benchmarks --only peer [--quick]        # in the report: the easy task (--quick: kinematic dynamics)
    python -m benchmarks.bench_brax_peer --easy [--quick] [--steps N]   # the same, alone, as a table
    python -m benchmarks.bench_brax_peer [--quick] [--steps N]          # the full eight-goal task

Both learners train fixed-rate SAC (20 Hz, 2 action dims) on the task reward R_t of
`LimoEnv(env_config(Config(algo="sac", ...)))` -- the same env object for both, which is
`LimoEnv(fixed_duration=0.05, dynamics=...)` with every other field at vtsrl's default -- with the
same env-step budget, num_envs, batch size, G updates per env step, replay size, learning rate,
gamma, tau, network sizes and random-prefill length (all read from one `vtsrl.config.Config`).
The quick variant uses the kinematic dynamics (cheap); the full one the bundled Transformer.

Reported per learner: env steps/s of training after compile (the timed segments after the first,
whose compiled program is reused), env steps/s with compile (every env step, prefill included, over
the wall-clock from the first call up to the end of training: for brax the `train()` call less its
own evaluations' `eval/walltime`, for ours init to the last chunk), the wall-clock of the whole
run, and the success rate on our fixed 100-task evaluation (`vtsrl.evaluation`: the same seeded
tasks, deterministic policy), with the median matmul rate sampled at each segment boundary of that
run (this machine's speed drifts by up to 2x over minutes) and the after-compile rate divided by it.
Ours runs twice: with the default update order, and with `actor_critics="previous"`, brax's order
(the actor's gradient against the critics before the step), so that the speed of the same math is
compared too.

Choices this file makes, and why:

- **device_put_replicated shim** (`envs/limo/brax_wrappers.py`). brax 0.14.2 calls
  `jax.device_put_replicated`, which JAX 0.10 removed (google/brax#671).
  `device_put_replicated_shim()` puts back, only while brax's `train` runs, an equivalent built from
  `jax.device_put`: the value stacked along a new leading axis of len(devices), sharded one slice
  per device. It is restored (removed) afterwards; the library does not carry it.
- **Resets and the time limit.** brax's default `wrap_env` is Vmap -> EpisodeWrapper ->
  AutoResetWrapper. Both wrappers conflict with LimoEnv: AutoResetWrapper resets to the *first*
  reset's state every time (each of the num_envs envs would replay one start and goal forever), and
  EpisodeWrapper's `truncation = 1 - done` at the limit is 0 when the env itself ends the episode at
  step 500, so brax would treat every time limit as a termination. So we pass
  `wrap_env_fn=wrap_for_brax` (`envs/limo/brax_wrappers.py`, public): a plain `VmapWrapper` around
  the auto-resetting LimoEnv (fresh random start and goal per episode, as our learner gets), plus
  `info["steps"]` (the episode's step count, which brax's `EvalWrapper` reads). LimoEnv already sets
  `done` (terminated or truncated) and `info["truncation"]`, which is all brax's SAC uses: discount
  = 1 - done, and the critic loss masks truncated transitions (`next_observation` there is the fresh
  start's observation, so it must not be bootstrapped from; ours bootstraps from
  `info["final_obs"]`). `episode_length=max_episode_steps` (500) only sets the length of brax's own
  evaluation unroll. `randomization_fn` is for brax `System` domain randomization and does not apply
  here.
- **Evaluation of brax's policy.** `make_policy(params, deterministic=True)` gives tanh(loc) of
  its Gaussian; `PolicyActor` presents it to `vtsrl.evaluation.make_evaluator` as an actor whose
  "mean" is atanh(action) (clipped 1e-6 inside [-1, 1]), so our evaluator's tanh returns brax's
  action (to ~1e-6) on exactly the tasks our learner is evaluated on.
- **Timing segments.** brax runs `num_evals - 1` training epochs after the prefill; we pass
  `num_evals = SEGMENTS + 1` and read each epoch's `training/sps` from `progress_fn` (brax runs its
  own small evaluation, `num_eval_envs` envs, between epochs; its time is excluded). Our learner
  runs the same number of chunks (`chunk_iterations` = the training iterations / SEGMENTS).

What still differs (brax's choices that `train` does not expose): brax starts the entropy
temperature at 1.0 (ours 0.12) with target entropy -0.5 dim(A) (ours -dim(A)); brax's prefill
acts with the untrained policy (ours draws uniform random actions); brax samples the G batches of
one step at once; its Gaussian scale is softplus + 0.001 (ours a tanh-bounded log std).
"""

import argparse
import contextlib
import dataclasses
import functools
import io
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.report import markdown_tables
from benchmarks.roofline import Roofline
from envs.limo import LimoEnv
from envs.limo.brax_wrappers import device_put_replicated, device_put_replicated_shim, wrap_for_brax  # noqa: F401
from vtsrl.algorithms import env_config
from vtsrl.config import Config, HParams
from vtsrl.evaluation import make_evaluator, summarize_evaluation
from vtsrl.learner import jit_chunk, make_learner

# The easy task (tests/vtsrl/test_learner.py::test_learns_an_easy_variant): one goal just outside the start
# pocket, round the corner, 100-step episodes. The full task is learned by neither SAC within the
# budgets this CPU affords (benchmarks/results/peer-100k.md), so speed "at equal success" needs one
# both learn. At EASY_STEPS brax's SAC and ours (either update order) solved all 100 evaluation tasks
# (kinematic dynamics, benchmarks/results/peer-easy.md).
EASY_GOALS = ((0.25, 0.0),)
EASY_EPISODE_STEPS = 100
EASY_STEPS = 40_000
QUICK_STEPS = 6_000  # env steps over all envs (2,512 of them the random prefill at 16 envs)
FULL_STEPS = 50_000
SEGMENTS = 4  # timed segments after the prefill: the first carries the compile
BRAX_EVAL_ENVS = 16  # brax's own between-epoch evaluation (not reported; kept small)


# --- brax's side: the policy adapter (the env wrapper and the shim are envs/limo/brax_wrappers.py) ---
class PolicyActor:
    """A deterministic action function in [-1, 1] presented as vtsrl's actor, for `make_evaluator`:
    apply(params, obs) -> (atanh(action), None), which the evaluator squashes back by tanh."""

    EPS = 1e-6

    def __init__(self, make_policy):
        self.make_policy = make_policy

    def apply(self, params, obs):
        action, _ = self.make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(0))
        return jnp.arctanh(jnp.clip(action, -1.0 + self.EPS, 1.0 - self.EPS)), None


def evaluate_policy(env: LimoEnv, actor, params, config: Config) -> dict:
    """Our fixed evaluation (config.eval_seed, config.eval_tasks) of `actor` with `params`."""
    evaluate = jax.jit(make_evaluator(env, actor, config.eval_seed, config.eval_tasks))
    return summarize_evaluation(evaluate(params), env.goals)


# --- the two runs -------------------------------------------------------------------------------
def peer_config(quick: bool, total_steps=None, **overrides) -> Config:
    steps = total_steps or (QUICK_STEPS if quick else FULL_STEPS)
    # brax sees only the env's R_t: vtsrl's default progress shaping moves into R_t (for SAC, R = R_t,
    # so delta progress x progress_shaping in R_t is the same reward) and relabeling is off for both.
    default = Config()
    same_task = dict(
        progress="delta", progress_scale=default.progress_shaping, progress_shaping=0.0, relabel_fraction=0.0
    )
    return Config(
        algo="sac", dynamics="kinematic" if quick else "default", total_steps=steps, **{**same_task, **overrides}
    )


def _check_supported(config: Config):
    if config.algo != "sac":
        raise ValueError("the peer comparison is fixed-rate SAC: Config(algo='sac')")
    if not (config.actor_lr == config.critic_lr):
        raise ValueError("brax's SAC has one learning rate: set actor_lr == critic_lr")
    if config.progress_shaping or config.relabel_fraction:
        raise ValueError("brax trains on the env's task reward alone: progress_shaping and relabel_fraction must be 0")


def brax_sac_settings(config: Config) -> dict:
    """The arguments of brax's sac.train that carry `config`: the peer trains with our
    hyperparameters, on our episode length and env count, with its deterministic evaluation."""
    with contextlib.redirect_stdout(io.StringIO()):
        from brax.training.agents.sac import networks as sac_networks

    _check_supported(config)
    return dict(
        episode_length=config.max_episode_steps,
        wrap_env_fn=wrap_for_brax,
        num_envs=config.num_envs,
        learning_rate=config.actor_lr,
        discounting=config.gamma,
        seed=config.seed,
        batch_size=config.batch_size,
        normalize_observations=False,
        reward_scaling=config.reward_scale,
        tau=config.tau,
        min_replay_size=config.random_steps,
        max_replay_size=config.buffer_capacity,
        grad_updates_per_step=config.updates_per_iteration,
        deterministic_eval=True,
        network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=config.hidden_sizes),
    )


def run_brax_sac(
    config: Config,
    env: LimoEnv | None = None,
    segments: int = SEGMENTS,
    num_eval_envs: int = BRAX_EVAL_ENVS,
    on_segment=lambda: None,
) -> dict:
    """brax.training.agents.sac.train on LimoEnv with config's budget and hyperparameters.
    -> timing, env steps and our evaluation of the deterministic policy."""
    with contextlib.redirect_stdout(io.StringIO()):
        from brax.training.agents.sac import train as sac_train

    settings = brax_sac_settings(config)
    env = env or LimoEnv(env_config(config))
    epochs = []  # (env steps after the epoch, its sps, training walltime so far)

    callback_seconds = [0.0]  # on_segment's own time, not charged to brax

    def progress(step, metrics):
        t = time.perf_counter()
        on_segment()
        callback_seconds[0] += time.perf_counter() - t
        if "training/sps" in metrics:
            epochs.append(
                (
                    int(step),
                    float(metrics["training/sps"]),
                    float(metrics["training/walltime"]),
                    float(metrics.get("eval/walltime", 0.0)),
                )
            )

    start = time.perf_counter()
    with device_put_replicated_shim():
        make_policy, params, metrics = sac_train.train(
            environment=env,
            num_timesteps=config.total_steps,
            num_eval_envs=num_eval_envs,
            num_evals=segments + 1,
            progress_fn=progress,
            **settings,
        )
        jax.block_until_ready(params)
    wall = time.perf_counter() - start - callback_seconds[0]
    eval_seconds = float(metrics.get("eval/walltime", 0.0))  # brax's own evaluations, compile included
    # brax's epochs are equal: ceil((budget - prefill) / (segments * num_envs)) actor steps each
    prefill = -(-config.random_steps // config.num_envs) * config.num_envs
    per_epoch = -(-(config.total_steps - prefill) // (segments * config.num_envs)) * config.num_envs
    total = epochs[-1][0]
    assert len(epochs) == segments and total == prefill + segments * per_epoch, (epochs, prefill, per_epoch)
    later_seconds = sum(per_epoch / sps for _, sps, _, _ in epochs[1:])
    evaluation = evaluate_policy(env, PolicyActor(make_policy), params, config)
    return {
        "env_steps": total,
        "prefill_env_steps": prefill,
        "updates": (total - prefill) // config.num_envs * config.updates_per_iteration,
        "steps_per_s_after_compile": (segments - 1) * per_epoch / later_seconds if later_seconds else math.nan,
        "steps_per_s_with_compile": total / (wall - eval_seconds),
        "first_segment_s": per_epoch / epochs[0][1],
        "wall_s": wall,
        "clean_success_rate": evaluation["clean_success_rate"],
        "eval_return": evaluation["return_mean"],
        "evaluation": evaluation,
        "make_policy": make_policy,
        "params": params,
    }


def run_vtsrl_sac(
    config: Config, env: LimoEnv | None = None, segments: int = SEGMENTS, on_segment=lambda: None
) -> dict:
    """Our learner on the same budget: warmup (random prefill), then `segments` compiled chunks;
    `on_segment()` is called after each (outside the timing), as brax's progress_fn is."""
    _check_supported(config)
    n = config.num_envs
    warmup = max(math.ceil(config.random_steps / n), math.ceil(config.batch_size / n))
    train_iterations = max(segments, math.ceil(config.total_steps / n) - warmup)
    config = dataclasses.replace(config, chunk_iterations=math.ceil(train_iterations / segments))
    learner = make_learner(config, env=env or LimoEnv(env_config(config)))
    hp = HParams.from_config(config)
    start = time.perf_counter()
    state = jax.jit(learner.init)(jax.random.PRNGKey(config.seed), hp)
    state, _ = jax.jit(functools.partial(learner.run_chunk, learn=False, iterations=learner.warmup_iterations))(
        state, hp
    )
    chunk = jit_chunk(learner)
    times, callback_seconds = [], 0.0  # on_segment's own time, not charged to training
    while int(state.iteration) < learner.total_iterations:
        t0 = time.perf_counter()
        state, _ = chunk(state, hp)
        jax.block_until_ready(state)
        times.append(time.perf_counter() - t0)
        t1 = time.perf_counter()
        on_segment()
        callback_seconds += time.perf_counter() - t1
    wall = time.perf_counter() - start - callback_seconds
    total = int(state.iteration) * n
    later = times[1:]
    evaluation = evaluate_policy(learner.env, learner.sac.actor, state.sac.actor_params, config)
    return {
        "env_steps": total,
        "prefill_env_steps": learner.warmup_iterations * n,
        "updates": int(state.updates),
        "steps_per_s_after_compile": len(later) * config.chunk_iterations * n / sum(later) if later else math.nan,
        "steps_per_s_with_compile": total / wall,
        "first_segment_s": times[0],
        "wall_s": wall,
        "clean_success_rate": evaluation["clean_success_rate"],
        "eval_return": evaluation["return_mean"],
        "evaluation": evaluation,
    }


REPORTED = (
    "env_steps",
    "prefill_env_steps",
    "updates",
    "steps_per_s_after_compile",
    "steps_per_s_with_compile",
    "first_segment_s",
    "wall_s",
    "clean_success_rate",
    "eval_return",
)


def bench_brax_peer(quick: bool = False, total_steps=None, easy: bool = False, **config_overrides) -> dict:
    """Rows for the report: brax's SAC and ours, same task and budget; `easy`: the one-goal task."""
    if easy:
        config_overrides = {"max_episode_steps": EASY_EPISODE_STEPS, **config_overrides}
        total_steps = total_steps or EASY_STEPS
    config = peer_config(quick, total_steps, **config_overrides)
    env = LimoEnv(env_config(config, **({"goals": EASY_GOALS} if easy else {})))
    label = (
        f"SAC 20 Hz, {config.dynamics} dynamics, {'easy task (one goal), ' if easy else ''}"
        f"{config.num_envs} envs, batch {config.batch_size}, G={config.updates_per_iteration}"
    )
    roofline = Roofline()
    rows = {}
    learners = (
        ("brax.training.agents.sac", run_brax_sac, config),
        ("vtsrl", run_vtsrl_sac, config),
        # the same update math as brax's: the actor's gradient against the critics before the step
        ("vtsrl, actor_critics=previous", run_vtsrl_sac, dataclasses.replace(config, actor_critics="previous")),
    )
    for name, run, learner_config in learners:
        samples = []  # the matmul rate at every segment boundary: the machine's speed during this run
        result = run(learner_config, env, on_segment=lambda: samples.append(roofline.sample()))
        gflops = float(np.median(samples))
        rows[f"{name}: {label}"] = {
            **{k: result[k] for k in REPORTED},
            "roofline_gflops": gflops,
            "steps_per_s_after_compile_per_roofline_gflops": result["steps_per_s_after_compile"] / gflops,
        }
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"kinematic dynamics, {QUICK_STEPS} env steps")
    parser.add_argument("--steps", type=int, default=None, help="env-step budget (overrides the default)")
    parser.add_argument(
        "--easy",
        action="store_true",
        help=f"the one-goal task {EASY_GOALS} both learners solve "
        f"({EASY_EPISODE_STEPS}-step episodes, {EASY_STEPS:,} env steps unless --steps)",
    )
    args = parser.parse_args(argv)
    print(markdown_tables(bench_brax_peer(quick=args.quick, total_steps=args.steps, easy=args.easy)))


if __name__ == "__main__":
    main()
