"""Screen of the clean-success default's levers: each one taken back alone, 3 seeds, one env-step budget.

    python -m experiments.learnability.levers --levers no_layer_norm --seeds 0 1 2
    python -m experiments.learnability.levers --report      # results/levers/table.md and curves.png

Every run is the default Config (MOSEAC, bundled Transformer) with one lever changed, trained for
HORIZON env steps and evaluated on the 100 evaluation tasks every 4 chunks (16,000 env steps), as the
default runs are. The budget is in env steps, not minutes, so what a lever buys is judged by what is
learned from the same experience, whatever else ran on the core; the updates/s cost of each lever is
measured apart (`make bench`). Runs go to runs/levers/<lever>-s<seed>/ (normal run folders; the
report also reads any folder linked there, such as the default's own seeds).
"""

import argparse
from pathlib import Path

from vtsrl.config import Config
from vtsrl.sweep import read_rows
from vtsrl.trainer import train

HERE = Path(__file__).parent
RUNS = Path("runs/levers")
HORIZON = 82_512  # the first evaluation at or after 80,000 env steps (2,512 warm-up steps, then 16,000 per evaluation)
BAR, BAR_GOAL = 0.9, 0.75  # clean success overall and on every goal

# Each lever undoes one part of the default, so the table reads "what the default loses without it".
LEVERS = {
    "default": {},
    "no_layer_norm": dict(critic_layer_norm=False),
    "chord_only_in_training": dict(line_check="chord"),  # evaluation still judges chord and arc
    "no_demonstrations": dict(demo_fraction=0.0),
    "demo_quarter": dict(demo_fraction=0.25),
    "goal_scaled": dict(goal_reward="scaled"),
    "actor_previous": dict(actor_critics="previous"),
}


def run_lever(name: str, seed: int, horizon: int = HORIZON) -> Path:
    run_dir = RUNS / f"{name}-s{seed}"
    if (run_dir / "eval.json").exists():
        raise FileExistsError(f"{run_dir} holds a finished run; remove it to run this lever again")
    config = Config(algo="moseac", seed=seed, total_steps=horizon, **LEVERS[name])
    train(config, run_dir=run_dir, progress=False, tensorboard=False)
    return run_dir


def evaluations(run_dir: Path, horizon: int) -> list:
    return [r for r in read_rows(run_dir / "metrics.jsonl") if "eval_clean_success" in r and r["env_steps"] <= horizon]


def at_bar(row: dict) -> bool:
    """An evaluation at the bar: clean success >= BAR with every goal >= BAR_GOAL."""
    return row["eval_clean_success"] >= BAR and row["eval_clean_min_goal_success"] >= BAR_GOAL


def first_at_bar(rows: list):
    return next((r for r in rows if at_bar(r)), None)


def _seed_of(run_dir: Path) -> int:
    return int(run_dir.name.rsplit("-s", 1)[1])


def report(out_dir: Path = HERE / "results" / "levers", runs: Path = RUNS, horizon: int = HORIZON) -> str:
    """table.md (per lever: clean success, worst goal and actions per clean task at the horizon, env
    steps to the bar, per seed) and curves.png; returns the table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    lines = [
        f"# Lever screen: clean success at {horizon:,} env steps (MOSEAC, default config, one lever changed)",
        "",
        "Per seed, in seed order. `--` : the bar (clean >= 90 % with every goal >= 75 %) not reached "
        "within the horizon.",
        "",
        "| lever | changes | clean success at horizon | worst goal at horizon | actions per clean task | "
        "env steps to the bar | seeds at the bar |",
        "|---|---|---|---|---|---|---|",
    ]
    ran = {
        name: [f for f in sorted(runs.glob(f"{name}-s*"), key=_seed_of) if (f / "metrics.jsonl").exists()]
        for name in LEVERS
    }
    ran = {name: folders for name, folders in ran.items() if folders}
    if not ran:
        raise FileNotFoundError(f"no lever runs under {runs}")
    fig, axes = plt.subplots(1, len(ran), figsize=(3.2 * len(ran), 3.0), sharey=True, squeeze=False)
    for ax, (name, folders) in zip(axes[0], ran.items()):
        fields = LEVERS[name]
        clean, worst, actions, to_bar = [], [], [], []
        for folder in folders:
            rows = evaluations(folder, horizon)
            last = rows[-1]
            clean.append(f"{last['eval_clean_success']:.2f}")
            worst.append(f"{last['eval_clean_min_goal_success']:.2f}")
            a = last.get("eval_energy")  # actions per clean task
            actions.append("--" if a is None or a != a else f"{a:.2f}")
            hit = first_at_bar(rows)
            to_bar.append("--" if hit is None else f"{hit['env_steps']:,}")
            ax.plot(
                [r["env_steps"] / 1000 for r in rows],
                [r["eval_clean_success"] for r in rows],
                label=f"seed {_seed_of(folder)}",
            )
        reached = sum(t != "--" for t in to_bar)
        changes = ", ".join(f"{k}={v}" for k, v in fields.items()) or "(none)"
        lines.append(
            f"| {name} | {changes} | {', '.join(clean)} | {', '.join(worst)} | {', '.join(actions)} | "
            f"{', '.join(to_bar)} | {reached} of {len(folders)} |"
        )
        ax.set_title(name, fontsize=8)
        ax.set_xlabel("env steps (thousands)")
        ax.axhline(BAR, color="grey", lw=0.5, ls="--")
        ax.legend(fontsize=6)
    axes[0][0].set_ylabel("clean success, 100 tasks")
    fig.tight_layout()
    fig.savefig(out_dir / "curves.png", dpi=110)
    table = "\n".join(lines) + "\n"
    (out_dir / "table.md").write_text(table)
    return table


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--levers", nargs="*", default=[], choices=sorted(LEVERS))
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--horizon", type=int, default=HORIZON, help="env steps per run (and the report's cut)")
    parser.add_argument("--report", action="store_true")
    args = parser.parse_args(argv)
    for name in args.levers:
        for seed in args.seeds:
            print(f"{name} seed {seed}: {run_lever(name, seed, args.horizon)}", flush=True)
    if args.report:
        print(report(horizon=args.horizon))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
