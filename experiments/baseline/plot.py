"""Learning curves of finished runs: evaluation clean success and training return against
wall-clock and env steps, one PNG, plus a markdown table of the final 100-task evaluations (clean
success first, plain success beside it).

    python -m experiments.baseline.plot runs/moseac runs/seac runs/sac \
        --out experiments/baseline/results
"""

import argparse
import json
from pathlib import Path

from vtsrl.files import read_jsonl


def load(run_dir: Path):
    rows = read_jsonl(run_dir / "metrics.jsonl")
    config = json.loads((run_dir / "config.json").read_text())["config"]
    final = json.loads((run_dir / "eval.json").read_text())
    return rows, config, final


def main(argv=None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=Path("experiments/baseline/results"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    lines = [
        "| run | algo | wall-clock (min) | env steps | updates | first clean >= 0.90 with every goal >= 0.75 "
        "(min, env steps, updates) | clean success (100 tasks, last evaluation) | min per-goal clean | "
        "energy (actions/clean task) | time (s/clean task) | plain success | return |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for i, run_dir in enumerate(args.runs):
        rows, config, final = load(run_dir)
        label = (
            f"{config['algo']}" + (f" {config['hz']:g} Hz" if config["algo"] == "sac" else "") + f" s{config['seed']}"
        )
        evals = [r for r in rows if "eval_clean_success" in r]
        hit = next(
            (r for r in evals if r["eval_clean_success"] >= 0.9 and r["eval_clean_min_goal_success"] >= 0.75), None
        )
        reached = f"{hit['wall_seconds'] / 60:.1f}, {hit['env_steps']:,}, {hit['updates']:,}" if hit else "not reached"
        color = f"C{i}"
        axes[0, 0].plot(
            [r["wall_seconds"] / 60 for r in evals], [r["eval_clean_success"] for r in evals], color=color, label=label
        )
        axes[0, 1].plot(
            [r["env_steps"] for r in evals], [r["eval_clean_success"] for r in evals], color=color, label=label
        )
        axes[1, 0].plot(
            [r["wall_seconds"] / 60 for r in rows], [r["train_return"] for r in rows], color=color, alpha=0.8
        )
        axes[1, 1].plot([r["env_steps"] for r in rows], [r["train_return"] for r in rows], color=color, alpha=0.8)
        last = rows[-1]
        solved = final["clean_success_rate"] > 0
        lines.append(
            f"| `{run_dir}` | {label} | {last['wall_seconds'] / 60:.1f} | {last['env_steps']:,} | "
            f"{last['updates']:,} | "
            f"{reached} | {final['clean_success_rate']:.2f} | {final['clean_min_goal_success']:.2f} | "
            + (f"{final['energy_mean']:.2f} ± {final['energy_std']:.2f}" if solved else "–")
        )
        lines[-1] += f" | {final['time_mean']:.3f} ± {final['time_std']:.3f}" if solved else " | –"
        lines[-1] += f" | {final['plain_success_rate']:.2f} | {final['return_mean']:.1f} |"
        per_goal = ", ".join(f"{g} {v['clean_success']:.2f}" for g, v in final["per_goal"].items())
        lines.append(f"| | per-goal clean success: {per_goal} | | | | | | | | | | |")
    for ax, (x, y) in zip(
        axes.ravel(),
        [
            ("wall-clock (min)", "eval clean success"),
            ("env steps", "eval clean success"),
            ("wall-clock (min)", "training episode return"),
            ("env steps", "training episode return"),
        ],
    ):
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        ax.grid(alpha=0.3)
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(args.out / "curves.png", dpi=110)
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
