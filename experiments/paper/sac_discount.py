"""SAC at its fixed rates with the discount per second (gamma ** D per step), with 1-step or n-step
returns: each rate's learning curves over its seeds, and whether each seed stays at the bar once
there, the measure the paper's SAC arms are chosen by.

    python -m experiments.paper.sac_discount          # -> sweeps/sac-per-second/report.md and curves.png
    python -m experiments.paper.sac_discount --root experiments/paper/sweeps/sac-n-step   # the n-step arms

The sweeps are `vtsrl sweep` runs, one compiled program per rate over its seeds (the commands are
in experiments/paper/README.md); each lands in sweeps/sac-per-second/sac_<rate>hz/ and resumes with
--resume. A seed is "at the bar" at an evaluation where clean success >= 0.9 with every goal >= 0.75
(the 100 fixed evaluation tasks); it "stays" when its last five evaluations all are.
"""

import argparse
import json
from pathlib import Path

import numpy as np

from experiments.learnability.levers import BAR, BAR_GOAL, at_bar, first_at_bar
from vtsrl.sweep import read_rows

HERE = Path(__file__).parent
STUDY = HERE / "sweeps" / "sac-per-second"
LAST = 5  # evaluations that must all be at the bar for a seed to stay there


def seed_curves(folder: Path) -> dict:
    """{seed: evaluation rows in env-step order} of one sweep folder."""
    return evaluations_by_seed(read_rows(folder / "metrics.jsonl"))


def evaluations_by_seed(rows) -> dict:
    """{seed: the evaluation rows among `rows`, in env-step order}, seeds in order."""
    curves = {}
    for row in rows:
        if "eval_clean_success" in row:
            curves.setdefault(int(row["seed"]), []).append(row)
    return {seed: sorted(rows, key=lambda r: r["env_steps"]) for seed, rows in sorted(curves.items())}


def seed_summary(rows: list) -> dict:
    """First env steps at the bar, the last evaluation, and whether the last LAST are all at it."""
    first = first_at_bar(rows)
    tail = rows[-LAST:]
    return {
        "evaluations": len(rows),
        "env_steps": rows[-1]["env_steps"],
        "final_clean": rows[-1]["eval_clean_success"],
        "final_worst_goal": rows[-1]["eval_clean_min_goal_success"],
        "last_clean_min": min(r["eval_clean_success"] for r in tail),
        "first_at_bar": first["env_steps"] if first else None,
        "stays_at_bar": len(tail) == LAST and all(at_bar(r) for r in tail),
    }


def study(root: Path = STUDY) -> dict:
    out = {}
    for folder in sorted(p for p in root.iterdir() if (p / "metrics.jsonl").exists()):
        recorded = json.loads((folder / "config.json").read_text())
        base, sweep = recorded["config"], recorded["sweep"]
        if len(sweep["values"]) != 1:
            raise SystemExit(f"{folder}: a study sweep holds one value of {sweep['field']}, not {sweep['values']}")
        curves = seed_curves(folder)
        out[folder.name] = {
            "hz": base["hz"],
            "discount": base["discount"],
            "n_step": base.get("n_step", 1),
            # one swept value per study sweep; the swept field, if gamma, replaces the base config's
            "gamma": sweep["values"][0] if sweep["field"] == "gamma" else base["gamma"],
            "total_steps": base["total_steps"],
            "finished": (folder / "summary.json").exists(),
            "seeds": {str(seed): seed_summary(rows) for seed, rows in curves.items()},
            "curves": {str(s): [[r["env_steps"], r["eval_clean_success"]] for r in rows] for s, rows in curves.items()},
        }
    return out


def markdown(result: dict) -> str:
    lines = [
        "# SAC at its fixed rates: learning curves at "
        + ", ".join(f"{arm['hz']:g}" for arm in result.values())
        + " Hz",
        "",
        "`python -m experiments.paper.sac_discount`. Per seed: clean success at its last evaluation (worst "
        f"goal), the least of its last {LAST}, the first env steps at the bar (clean >= {BAR:.0%} with every "
        f"goal >= {BAR_GOAL:.0%}), and whether its last {LAST} evaluations are all at it.",
        "",
        "| arm | discount, gamma, n-step | env steps (of budget) | seed | final clean (worst goal) | "
        f"least of last {LAST} | first at the bar | stays at the bar |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, arm in result.items():
        for seed, s in arm["seeds"].items():
            budget = f"{s['env_steps']:,} of {arm['total_steps']:,}" + ("" if arm["finished"] else " (running)")
            first = f"{s['first_at_bar']:,}" if s["first_at_bar"] is not None else "--"
            lines.append(
                f"| {name} | {arm['discount']}, {arm['gamma']}, {arm.get('n_step', 1)} | {budget} | {seed} | "
                f"{s['final_clean']:.2f} ({s['final_worst_goal']:.2f}) | {s['last_clean_min']:.2f} | {first} | "
                f"{'yes' if s['stays_at_bar'] else 'no'} |"
            )
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(result), figsize=(5 * len(result), 3.8), squeeze=False)
    for ax, (name, arm) in zip(axes[0], result.items()):
        for seed, points in arm["curves"].items():
            x, y = np.array(points).T
            ax.plot(x, y, marker=".", label=f"seed {seed}")
        ax.axhline(BAR, color="k", lw=0.8, ls="--")
        title = f"{name} ({arm['discount']}, gamma {arm['gamma']}, n-step {arm.get('n_step', 1)})"
        ax.set(title=title, xlabel="env steps", ylim=(0, 1.02))
        ax.set_ylabel("clean success (100 tasks)")
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=STUDY, help="the folder of the rates' sweep folders")
    args = parser.parse_args(argv)
    result = study(args.root)
    text = markdown(result)
    (args.root / "report.md").write_text(text)
    (args.root / "report.json").write_text(json.dumps(result, indent=1))
    plot(result, args.root / "curves.png")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
