"""The peers on the clean task: clean success over wall-clock for brax's own SAC trainer, our SAC
with and without demonstrations and our MOSEAC, each trained alone on one core with the default env
settings, judged on the same 100 evaluation tasks.

    taskset -c 1 python -m benchmarks.bench_peers_clean brax --minutes 60 --run-dir runs/peers-clean/brax-sac-20hz
    taskset -c 0 python -m train train --algo sac --hz 20 --demo-fraction 0 --steps 1500000 --minutes 60 \\
        --run-dir runs/peers-clean/sac-20hz-no-demos
    taskset -c 0 python -m train train --algo moseac --run-dir runs/peers-clean/moseac
    taskset -c 1 python -m train train --algo sac --hz 20 --run-dir runs/peers-clean/sac-20hz
    python -m benchmarks.bench_peers_clean report --runs runs/peers-clean   # -> benchmarks/results/peers-clean.*

brax's SAC (`brax.training.agents.sac.train`) trains on the env of `peer_config`: SAC at 20 Hz on
the clean task with the default env settings (the line clearance, the Transformer dynamics), the
progress shaping moved into the env's reward (brax sees only R_t), no relabeling. brax's `train`
hands its parameters out only through checkpoints, so it saves one every `--eval-every` env steps
(`checkpoint_logdir`), and after training each is judged by `vtsrl.evaluation` on the tasks our
learners are judged on. A run stops at the first epoch past `--minutes`; the checkpoints written so
far are kept, and `brax --evaluate-only` judges them again without training.

Wall-clock. Ours: `wall_seconds` of the run's metrics (set-up, compile, demonstrations, training
and its own evaluations). brax's: from the `train` call, less brax's own between-epoch evaluation
(`eval/walltime`, kept at one env) and this file's callback; its checkpoint saves stay charged to it.
"""

import argparse
import contextlib
import io
import json
import math
import pathlib
import textwrap
import time

import jax
import numpy as np

from benchmarks.bench_brax_peer import PolicyActor, brax_sac_settings, peer_config
from envs.limo import LimoEnv
from envs.limo.brax_wrappers import device_put_replicated_shim
from vtsrl.algorithms import env_config
from vtsrl.evaluation import make_evaluator, summarize_evaluation

BAR = 0.9  # the clean-success bar the table's "time to" columns read
EVAL_EVERY = 16_000  # env steps between brax checkpoints: our learner's default evaluation interval
BRAX_BUDGET = 3_000_016  # env steps brax is told it has; the --minutes stop ends the run first
CURVE = "curve.json"


class OutOfTime(Exception):
    """Raised from brax's progress_fn to end `train` at the wall-clock limit."""


def _brax_networks(config, env):
    with contextlib.redirect_stdout(io.StringIO()):
        from brax.training.agents.sac import networks as sac_networks
    network = sac_networks.make_sac_networks(
        env.observation_size, env.action_size, hidden_layer_sizes=config.hidden_sizes
    )
    return sac_networks, network


def train_brax(config, env, run_dir: pathlib.Path, minutes: float, eval_every: int = EVAL_EVERY) -> list:
    """brax's SAC on `env` until `minutes` of wall-clock; checkpoints under run_dir/checkpoints.
    -> [(env_steps, wall_seconds)] per epoch (wall less brax's own evaluation)."""
    with contextlib.redirect_stdout(io.StringIO()):
        from brax.training.agents.sac import train as sac_train

    settings = brax_sac_settings(config)
    prefill = -(-config.random_steps // config.num_envs) * config.num_envs
    epochs = math.ceil((BRAX_BUDGET - prefill) / eval_every)
    progress, callback_seconds = [], [0.0]
    start = time.perf_counter()

    def on_progress(step, metrics):
        t = time.perf_counter()
        wall = t - start - callback_seconds[0] - float(metrics.get("eval/walltime", 0.0))
        if step == 0:  # brax's evaluation of the initial policy, before any training
            return
        progress.append((int(step), wall))
        (run_dir / "progress.json").write_text(json.dumps(progress))
        callback_seconds[0] += time.perf_counter() - t
        if wall > minutes * 60:
            raise OutOfTime

    with device_put_replicated_shim(), contextlib.suppress(OutOfTime):
        sac_train.train(
            environment=env,
            num_timesteps=BRAX_BUDGET,
            num_eval_envs=1,
            num_evals=epochs + 1,
            progress_fn=on_progress,
            checkpoint_logdir=str((run_dir / "checkpoints").resolve()),
            **settings,
        )
    return progress


def evaluate_brax_checkpoints(config, env, run_dir: pathlib.Path) -> list:
    """Our evaluation of every checkpoint brax wrote, in env-step order -> the curve's rows."""
    from brax.training.agents.sac import checkpoint as sac_checkpoint

    sac_networks, network = _brax_networks(config, env)
    actor = PolicyActor(sac_networks.make_inference_fn(network))
    evaluate = jax.jit(make_evaluator(env, actor, config.eval_seed, config.eval_tasks))
    walls = dict(json.loads((run_dir / "progress.json").read_text()))
    rows = []
    for path in sorted((run_dir / "checkpoints").iterdir()):
        steps = int(path.name)
        if steps not in walls:  # an epoch whose progress call never came (the run was killed mid-save)
            continue
        summary = summarize_evaluation(evaluate(tuple(sac_checkpoint.load(path.resolve()))), env.goals)
        rows.append(_row(steps, walls[steps], summary["clean_success_rate"], summary["clean_min_goal_success"]))
    return rows


def _row(env_steps, wall_seconds, clean, worst_goal):
    return {"env_steps": env_steps, "wall_seconds": wall_seconds, "clean_success": clean, "worst_goal": worst_goal}


def run_brax(args):
    run_dir = pathlib.Path(args.run_dir)
    config = peer_config(False, BRAX_BUDGET, seed=args.seed)
    env = LimoEnv(env_config(config))
    if not args.evaluate_only:
        if (run_dir / CURVE).exists():
            raise SystemExit(f"{run_dir / CURVE} exists: a finished run is not overwritten (choose another --run-dir)")
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(
            json.dumps({"minutes": args.minutes, "config": config.to_dict()}, indent=1)
        )
        train_brax(config, env, run_dir, args.minutes, args.eval_every)
    rows = evaluate_brax_checkpoints(config, env, run_dir)
    (run_dir / CURVE).write_text(json.dumps({"learner": "brax.training.agents.sac, 20 Hz", "curve": rows}, indent=1))
    print(f"{len(rows)} checkpoints judged; last clean success {rows[-1]['clean_success']:.2f}" if rows else "none")


def vtsrl_curve(run_dir: pathlib.Path) -> list:
    """The evaluations a `python -m train train` run logged, as the curve's rows."""
    rows = []
    for line in (run_dir / "metrics.jsonl").read_text().splitlines():
        m = json.loads(line)
        if "eval_clean_success" in m:
            rows.append(
                _row(m["env_steps"], m["wall_seconds"], m["eval_clean_success"], m["eval_clean_min_goal_success"])
            )
    return rows


def vtsrl_training_rate(run_dir: pathlib.Path) -> float:
    """Median env steps/s of a run's chunks, its evaluations left out (the trainer times each chunk alone)."""
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return float(np.median([json.loads(line)["env_steps_per_second"] for line in lines]))


def brax_training_rate(curve: list) -> float:
    """Median env steps/s of brax's epochs (its wall less its own evaluations)."""
    steps = np.diff([0] + [r["env_steps"] for r in curve])
    walls = np.diff([0.0] + [r["wall_seconds"] for r in curve])
    return float(np.median(steps[1:] / walls[1:])) if len(curve) > 1 else float(steps[0] / walls[0])


def first_at(rows, bar=BAR):
    return next((r for r in rows if r["clean_success"] >= bar), None)


def summarize(name, rows, minutes_cap=60.0, training_rate=float("nan")) -> dict:
    inside = [r for r in rows if r["wall_seconds"] <= minutes_cap * 60] or rows[:1]
    hit = first_at(inside)
    best = max(inside, key=lambda r: (r["clean_success"], -r["wall_seconds"]))
    last = inside[-1]
    return {
        "learner": name,
        "minutes_to_bar": hit["wall_seconds"] / 60 if hit else None,
        "env_steps_to_bar": hit["env_steps"] if hit else None,
        "best_clean": best["clean_success"],
        "best_at_minutes": best["wall_seconds"] / 60,
        "last_clean": last["clean_success"],
        "last_worst_goal": last["worst_goal"],
        "minutes": last["wall_seconds"] / 60,
        "env_steps": last["env_steps"],
        "env_steps_per_second": last["env_steps"] / last["wall_seconds"],
        "training_env_steps_per_second": training_rate,
    }


# the learners of the report: (label, folder under --runs, kind)
LEARNERS = (
    ("vtsrl MOSEAC (the default)", "moseac", "vtsrl"),
    ("vtsrl SAC 20 Hz (its default: with demonstrations)", "sac-20hz", "vtsrl"),
    ("vtsrl SAC 20 Hz, no demonstrations", "sac-20hz-no-demos", "vtsrl"),
    ("brax SAC 20 Hz (brax.training.agents.sac)", "brax-sac-20hz", "brax"),
)


def report(args):
    runs = pathlib.Path(args.runs)
    curves, rows = {}, []
    for label, folder, kind in LEARNERS:
        path = runs / folder
        if kind == "brax":
            curve = json.loads((path / CURVE).read_text())["curve"]
            rate = brax_training_rate(curve)
        else:
            curve, rate = vtsrl_curve(path), vtsrl_training_rate(path)
        curves[label] = curve
        rows.append(summarize(label, curve, args.cap, rate))
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"rows": rows, "curves": curves}, indent=1))
    _plot(curves, out.with_suffix(".png"), args.cap)
    out.with_suffix(".md").write_text(_markdown(rows, args.cap, args.beside))
    print(out.with_suffix(".md").read_text())


def _fmt(x, spec):
    return "not reached" if x is None else format(x, spec)


def _markdown(rows, cap, beside="") -> str:
    commands = __doc__.split("\n\n")[1]
    lines = [
        "# The peers on the clean task: clean success over wall-clock, one core each",
        "",
        f"```\n{textwrap.dedent(commands).strip()}\n```",
        "",
        *([beside, ""] if beside else []),
        f"| learner | minutes to {BAR:.0%} clean | env steps to {BAR:.0%} | best clean (at min) | "
        f"last clean (worst goal) | minutes run | env steps/s, all in | env steps/s, training (median chunk) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['learner']} | {_fmt(r['minutes_to_bar'], '.1f')} | {_fmt(r['env_steps_to_bar'], ',')} | "
            f"{r['best_clean']:.2f} ({r['best_at_minutes']:.1f}) | "
            f"{r['last_clean']:.2f} ({r['last_worst_goal']:.2f}) | "
            f"{r['minutes']:.1f} | {r['env_steps_per_second']:.0f} | {r['training_env_steps_per_second']:.0f} |"
        )
    return "\n".join(lines) + f"\n\nCapped at {cap:.0f} min of wall-clock; clean success on the 100 evaluation tasks.\n"


def _plot(curves, path, cap):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for label, curve in curves.items():
        ax.plot([r["wall_seconds"] / 60 for r in curve], [r["clean_success"] for r in curve], marker=".", label=label)
    ax.axhline(BAR, color="grey", lw=0.8, ls="--")
    ax.set(
        xlabel="wall-clock, minutes (one core each)", ylabel="clean success (100 tasks)", xlim=(0, cap), ylim=(0, 1.02)
    )
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    brax = sub.add_parser("brax", help="train brax's SAC on the clean task and judge its checkpoints")
    brax.add_argument("--run-dir", required=True)
    brax.add_argument("--minutes", type=float, default=60.0)
    brax.add_argument("--seed", type=int, default=0)
    brax.add_argument("--eval-every", type=int, default=EVAL_EVERY, help="env steps between checkpoints")
    brax.add_argument("--evaluate-only", action="store_true", help="judge the checkpoints already in --run-dir")
    rep = sub.add_parser("report", help="the table and curves of the learners")
    rep.add_argument(
        "--runs", default="runs/peers-clean", help="folder holding " + ", ".join(f for _, f, _ in LEARNERS)
    )
    rep.add_argument("--out", default="benchmarks/results/peers-clean.md")
    rep.add_argument("--cap", type=float, default=60.0, help="minutes of wall-clock each learner is read up to")
    rep.add_argument("--beside", default="", help="what ran beside the timed runs, for the report's text")
    args = parser.parse_args(argv)
    run_brax(args) if args.command == "brax" else report(args)


if __name__ == "__main__":
    main()
