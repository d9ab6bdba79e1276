"""Learnability study: train named candidate configs for a wall-clock budget over seeds,
recording success on the fixed 100-task evaluation against wall-clock and env steps.

    python -m experiments.learnability.run --candidates paper delta_geodesic full --seeds 0 1 2 --minutes 8
    python -m experiments.learnability.run --report      # table.md and curves.png from results/

Every run writes runs/learnability/<candidate>-s<seed>/ (a normal run folder); the report reads
their metrics.jsonl. Runs are sequential unless --parallel, and the table says which.
"""

import argparse
from pathlib import Path

from vtsrl.config import PRESETS, Config
from vtsrl.sweep import read_rows
from vtsrl.trainer import train

HERE = Path(__file__).parent
RUNS = Path("runs/learnability")

BASE = dict(total_steps=50_000_000, eval_every_chunks=2)  # the bundled Transformer dynamics, as `make train`
# Every candidate starts from the paper preset (the defaults when these runs were made) and changes a
# few fields; "paper" is the literal reward of the paper. "shaped*" and later pay geodesic progress
# outside the duration factor (Config.progress_shaping), so MOSEAC's D_min/D and alpha_eps act on
# the paper's R_t alone. "clear_g95" is Config()'s default since this study.
_PAPER = PRESETS["paper"]
_SHAPED = dict(_PAPER, progress="none", distance="geodesic", progress_shaping=50.0, gamma=0.99)
CANDIDATES = {
    "paper": dict(_PAPER),
    "delta_geodesic": dict(_PAPER, progress="delta", distance="geodesic"),
    "delta_geodesic_g99": dict(_PAPER, progress="delta", distance="geodesic", gamma=0.99),
    "relabel": dict(_PAPER, progress="delta", distance="geodesic", gamma=0.99, relabel_fraction=0.5),
    "explore": dict(_PAPER, progress="delta", distance="geodesic", gamma=0.99, random_start_fraction=0.5),
    "full": dict(
        _PAPER, progress="delta", distance="geodesic", gamma=0.99, relabel_fraction=0.5, random_start_fraction=0.5
    ),
    "shaped": dict(_SHAPED),
    "shaped_relabel": dict(_SHAPED, relabel_fraction=0.5, random_start_fraction=0.3),
    "shaped_relabel_256x2": dict(_SHAPED, relabel_fraction=0.5, random_start_fraction=0.3, hidden_sizes=(256, 256)),
    "shaped_relabel_128x2": dict(_SHAPED, relabel_fraction=0.5, random_start_fraction=0.3, hidden_sizes=(128, 128)),
    # the geodesic's paths keep 0.12 m from the lines, so the shaping no longer pulls onto them
    "clear": dict(
        _SHAPED, geodesic_clearance=0.12, relabel_fraction=0.5, random_start_fraction=0.3, hidden_sizes=(256, 256)
    ),
    "clear_g95": dict(
        _SHAPED,
        geodesic_clearance=0.12,
        relabel_fraction=0.5,
        random_start_fraction=0.3,
        hidden_sizes=(256, 256),
        gamma=0.95,
    ),
    # crossing into a region ends the episode (the map's lines become walls), as a robot should treat them
    "lanes": dict(
        _SHAPED,
        geodesic_clearance=0.12,
        relabel_fraction=0.5,
        random_start_fraction=0.3,
        hidden_sizes=(256, 256),
        gamma=0.95,
        line_crossing="terminate",
    ),
    # the line and boundary charges paid flat, outside the duration factor (a long step across a
    # line costs the full -30)
    "flat": dict(
        _SHAPED,
        geodesic_clearance=0.12,
        relabel_fraction=0.5,
        random_start_fraction=0.3,
        hidden_sizes=(256, 256),
        gamma=0.95,
        charges="flat",
    ),
}


def run_candidate(
    name: str, seed: int, minutes: float, algo: str, overrides: dict, target_success=None, tag: str = ""
) -> Path:
    config = Config(algo=algo, seed=seed, **{**BASE, **CANDIDATES[name], **overrides})
    run_dir = RUNS / f"{algo}-{name}{tag}-s{seed}"
    train(
        config,
        run_dir=run_dir,
        progress=False,
        tensorboard=False,
        max_seconds=minutes * 60,
        target_success=target_success,
    )
    return run_dir


def load_curves(run_dir: Path):
    return [r for r in read_rows(run_dir / "metrics.jsonl") if "eval_clean_success" in r]


def at_minutes(curve: list, minutes: float):
    """The last evaluation row at or before `minutes` of wall-clock (None if there is none)."""
    rows = [r for r in curve if r["wall_seconds"] <= minutes * 60]
    return rows[-1] if rows else None


def report(out_dir: Path = HERE / "results", runs: Path = RUNS, horizon: float = 8.0, early: float = 5.0) -> None:
    """table.md and curves.png over every run folder under `runs` (symlinks included), each curve
    cut at `horizon` minutes so candidates compare on one budget; `early` adds success at that
    minute (every run reaches it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    groups: dict[str, list] = {}
    for run_dir in sorted(runs.glob("*-s*")):
        if (run_dir / "metrics.jsonl").exists():
            curve = [r for r in load_curves(run_dir) if r["wall_seconds"] <= horizon * 60]
            groups.setdefault(run_dir.name.rsplit("-s", 1)[0], []).append((run_dir, curve))
    lines = [
        f"Curves cut at {horizon:g} min of wall-clock (or the run's end, if shorter); one run per core, "
        "two at a time. Per seed in seed order.",
        "",
        f"| candidate | seeds | minutes run | env steps | updates | success at {early:g} min | "
        f"final success (<= {horizon:g} min) | best success (min into the run) | min per-goal success at best | "
        "line-step share (last chunk) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    fig, ax = plt.subplots(figsize=(8, 5))
    for name, runs in groups.items():
        finals = [c[-1] for _, c in runs if c]
        if not finals:
            continue
        mean = lambda key: sum(f[key] for f in finals) / len(finals)
        per_seed = ", ".join(f"{f['eval_clean_success']:.2f}" for f in finals)
        early_rows = [at_minutes(c, early) for _, c in runs if c]
        at_early = ", ".join("-" if r is None else f"{r['eval_clean_success']:.2f}" for r in early_rows)
        bests = [
            max(c, key=lambda r: (r["eval_clean_success"], r["eval_clean_min_goal_success"])) for _, c in runs if c
        ]
        best = ", ".join(f"{b['eval_clean_success']:.2f} ({b['wall_seconds'] / 60:.1f})" for b in bests)
        best_goal = ", ".join(f"{b['eval_min_goal_success']:.2f}" for b in bests)
        line_share = ", ".join(f"{f['line_step_fraction']:.2f}" for f in finals)
        lines.append(
            f"| {name} | {len(finals)} | {mean('wall_seconds') / 60:.1f} | {mean('env_steps'):,.0f} | "
            f"{mean('updates'):,.0f} | {at_early} | {per_seed} | {best} | {best_goal} | {line_share} |"
        )
        for i, (_, c) in enumerate(runs):
            ax.plot(
                [r["wall_seconds"] / 60 for r in c],
                [r["eval_clean_success"] for r in c],
                color=f"C{list(groups).index(name) % 10}",
                alpha=0.8,
                label=name if i == 0 else None,
            )
    ax.set_xlabel("wall-clock (min)")
    ax.set_ylabel("success on the 100 evaluation tasks")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "curves.png", dpi=120)
    (out_dir / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--candidates", nargs="*", default=[], choices=sorted(CANDIDATES))
    parser.add_argument("--seeds", nargs="*", type=int, default=[0])
    parser.add_argument("--minutes", type=float, default=8.0)
    parser.add_argument("--algo", default="moseac")
    parser.add_argument("--num-envs", type=int, default=None)
    parser.add_argument("--updates-per-iteration", type=int, default=None)
    parser.add_argument(
        "--target-success",
        type=float,
        default=None,
        help="stop a run once it reaches this success with every goal >= 0.75 (time-to-success)",
    )
    parser.add_argument("--report", action="store_true")
    parser.add_argument("--horizon", type=float, default=8.0, help="cut every curve at this many minutes (report)")
    args = parser.parse_args(argv)
    overrides = {
        k: v
        for k, v in (("num_envs", args.num_envs), ("updates_per_iteration", args.updates_per_iteration))
        if v is not None
    }
    for name in args.candidates:
        for seed in args.seeds:
            tag = "".join(
                f"-{ {'num_envs': 'envs', 'updates_per_iteration': 'G'}[k] }{v}" for k, v in overrides.items()
            )  # e.g. -envs32-G4
            path = run_candidate(name, seed, args.minutes, args.algo, overrides, args.target_success, tag)
            print(f"{name} seed {seed}: {path}", flush=True)
    if args.report or not args.candidates:
        report(horizon=args.horizon)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
