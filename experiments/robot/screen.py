"""Which learners, holds and models drive the robot as cleanly as they drive their env, and with how
few commands: the screen behind the product's default.

    python -m experiments.robot.screen --arms moseac seac --seeds 0 1    # train, export, drive (resumable)
    python -m experiments.robot.screen --report                          # results/screen.md, screen.png

Every arm is the default run (`python -m train train`: the bundled Transformer, 300,512 env steps)
with the flags in ARMS. Its final policy is exported and driven on three simulated robots, 16 drives
per goal from starts near the paper's (`python -m train dynamics drive`): `default` (the robot the
bundled model was fitted to), `shifted` (another floor and motor) and `random-7`, a robot drawn
between the two (results/random-robot-7.json: neither of them). Each step is the command a user
types, run in runs/robot-screen/<arm>-s<seed>/ and skipped once its output exists; the figures each
drive printed go to results/screen/<arm>-s<seed>.json as soon as they exist.

    python -m experiments.robot.screen --before      # the hollow points: policies of the env's previous step

`--before` drives, the same way, the paper comparison's seed-0 MOSEAC and SAC 20 Hz policies
(experiments/paper/sweeps/full/, trained when the env moved the robot by one Euler step per hold):
what the robot made of policies trained before the env and the robot became one physical robot.
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from envs.dynamics_pipeline import robot_sim
from experiments.paper.report import pareto_front

HERE = Path(__file__).parent
RESULTS = HERE / "results" / "screen"
RUNS = Path("runs/robot-screen")
RANDOM_ROBOT_SEED = 7
ROBOTS = ("default", "shifted", f"random-{RANDOM_ROBOT_SEED}")
# Arms screened while the default kept no clearance from the lines name it as 0, so their flags say what they ran.
NO_CLEARANCE = ["--line-clearance", "0"]
ARMS = {
    "moseac": [],  # the product's default: MOSEAC, holds of 0.02-0.5 s, 5 cm clear of the lines in training
    "moseac_no_clearance": NO_CLEARANCE,  # the default before
    "moseac_hold_0.25": ["--d-max", "0.25", *NO_CLEARANCE],
    "seac": ["--algo", "seac"],  # SEAC's default keeps no clearance (vtsrl.config.LEARNER_LINE_CLEARANCE)
    "seac_clearance_0.05": ["--algo", "seac", "--line-clearance", "0.05"],
    "sac_20hz": ["--algo", "sac", "--hz", "20", *NO_CLEARANCE],
    "moseac_mlp_model": ["--dynamics", "mlp"],  # the distilled MLP in place of the Transformer
}
# Arms that drive another arm's policy with the controller's line guard on (m): nothing trained anew.
GUARDED = {
    "moseac_no_clearance_guard_0.05": ("moseac_no_clearance", 0.05),
    "seac_guard_0.05": ("seac", 0.05),
    "moseac_guard_0.05": ("moseac", 0.05),
}


def robot_file(name: str) -> str:
    """A robot's --robot argument: its name, or for the drawn one its file (written once)."""
    if not name.startswith("random-"):
        return name
    path = HERE / "results" / f"random-robot-{RANDOM_ROBOT_SEED}.json"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        robot_sim.write_robot(path, robot_sim.random_robot(RANDOM_ROBOT_SEED))
    return os.path.relpath(path)


def _run(command: list) -> str:
    print("[screen]", " ".join(["python", "-m", "train", *command]), file=sys.stderr, flush=True)
    result = subprocess.run([sys.executable, "-m", "train", *command], capture_output=True, text=True)
    if result.returncode != 0:
        sys.stderr.write(result.stdout[-2000:] + result.stderr[-4000:])
        raise SystemExit(f"[screen] failed (exit {result.returncode}); run the same command again to continue")
    return result.stdout


def drive(run_dir: Path, robot: str, seed: int, line_guard: float = 0.0) -> dict:
    """The run's exported policy driven on `robot`, 16 drives per goal (drive seed 1000 + the
    training seed), recorded in run_dir/drive-<robot>[-guard-<m>]; -> the figures the drive printed."""
    out = run_dir / (f"drive-{robot}-guard-{line_guard:g}" if line_guard else f"drive-{robot}")
    flags = ["--policy", str(run_dir / "policy.onnx"), "--robot", robot_file(robot), "--tasks-per-goal", "16",
             "--seed", str(1000 + seed), "--out", str(out)]  # fmt: skip
    guard = ["--line-guard", f"{line_guard:g}"] if line_guard else []
    return json.loads(_run(["dynamics", "drive", *flags, *guard]).strip().splitlines()[-1])


def env_figures(evaluation: Path) -> dict:
    """A final policy's evaluation in its env (an eval.json): clean success, actions and seconds per task."""
    e = json.loads(evaluation.read_text())
    return {"clean_success": e["clean_success_rate"], "actions": e["energy_mean"], "seconds": e["time_mean"]}


def run_arm(arm: str, seed: int) -> dict:
    """Train, export and drive one arm's seed; -> the record written to results/screen/. A GUARDED
    arm drives its base arm's policy (trained and driven first if it is not yet) with the guard on."""
    if arm in GUARDED:
        return run_guarded(arm, seed)
    run_dir = RUNS / f"{arm}-s{seed}"
    out = RESULTS / f"{arm}-s{seed}.json"
    record = json.loads(out.read_text()) if out.exists() else {"arm": arm, "seed": seed, "flags": ARMS[arm]}
    if not (run_dir / "policy.npz").exists():
        resume = ["--resume"] if run_dir.exists() else []
        _run(["train", "--seed", str(seed), *ARMS[arm], "--run-dir", str(run_dir), *resume])
    if not (run_dir / "policy.onnx").exists():
        _run(["export", "--run", str(run_dir)])
    if (run_dir / "eval.json").exists() or "env" not in record:
        record["env"] = env_figures(run_dir / "eval.json")
    return _drive_robots(record, run_dir, seed, out)


def run_guarded(arm: str, seed: int) -> dict:
    """A GUARDED arm: its base arm's policy (run_arm first) driven on each robot with the line guard."""
    base, line_guard = GUARDED[arm]
    base_record = run_arm(base, seed)
    out = RESULTS / f"{arm}-s{seed}.json"
    record = json.loads(out.read_text()) if out.exists() else {"arm": arm, "seed": seed}
    record.update(flags=[*ARMS[base], "(drive) --line-guard", f"{line_guard:g}"], env=base_record["env"])
    return _drive_robots(record, RUNS / f"{base}-s{seed}", seed, out, line_guard)


def _drive_robots(record: dict, run_dir: Path, seed: int, out: Path, line_guard: float = 0.0) -> dict:
    """Each robot not yet in the record driven, the record written after each."""
    for robot in ROBOTS:
        if robot in record.get("robots", {}):
            continue
        record.setdefault("robots", {})[robot] = drive(run_dir, robot, seed, line_guard)
        RESULTS.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    return record


BEFORE = {"before: moseac": "moseac", "before: sac_20hz": "sac_20hz"}  # arm -> the paper sweep it comes from


def run_before(arm: str) -> dict:
    """Drive an earlier policy (BEFORE) on the default and shifted robots, as run_arm drives."""
    import shutil

    sweep = HERE.parent / "paper" / "sweeps" / "full" / BEFORE[arm]
    run_dir = RUNS / arm.replace(": ", "-")
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / "policy.onnx").exists():
        shutil.copy(sweep / "policies" / "run-000.npz", run_dir / "policy.npz")
        _run(["export", "--run", str(run_dir)])
    record = {
        "arm": arm,
        "seed": 0,
        "flags": [],
        "robots": {},
        "env": env_figures(sweep / "evals" / "run-000.json"),
    }
    for robot in ROBOTS[:2]:
        record["robots"][robot] = drive(run_dir, robot, 0)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{arm.replace(': ', '-')}-s0.json").write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    return record


def records() -> list:
    return [json.loads(p.read_text()) for p in sorted(RESULTS.glob("*.json"))]


def _cell(drives) -> str:
    if drives is None:
        return "–"
    lo, hi = drives["clean_success_interval"]
    stalled = drives["stops"].get("decision limit", 0)
    return (
        f"**{drives['clean_success_rate']:.3f}** ({lo:.2f}-{hi:.2f}) of {drives['tasks']}, "
        f"{drives['commands_per_drive']:.2f}, {drives['left_the_map']}, {stalled}"
    )


def report() -> str:
    """The table and the picture of every arm-seed with drives on the default robot (an earlier
    point, `before`, may lack the others)."""
    rows = [r for r in records() if "default" in r.get("robots", {})]
    lines = [
        "| arm | seed | env clean success (actions) | "
        + " | ".join(f"`{b}`: clean (95 % interval), commands, off the map, stalled" for b in ROBOTS)
        + " |",
        "|---|---|---|" + "---|" * len(ROBOTS),
    ]
    for r in rows:
        env = r["env"]
        cells = [_cell(r["robots"].get(b)) for b in ROBOTS]
        lines.append(
            f"| {r['arm']} | {r['seed']} | {env['clean_success']:.2f} ({env['actions']:.2f}) | "
            + " | ".join(cells)
            + " |"
        )
    text = "\n".join(lines) + "\n"
    (RESULTS.parent / "screen.md").write_text(text)
    if rows:
        picture(rows, RESULTS.parent / "screen.png")
    return text


def picture(rows: list, path: Path) -> None:
    """Robot clean success against commands per drive, one panel per robot, every arm-seed a point,
    the Pareto front drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    arms = sorted({r["arm"] for r in rows})
    colours = dict(zip(arms, plt.cm.tab10(np.linspace(0, 1, 10))))
    fig, axes = plt.subplots(1, len(ROBOTS), figsize=(5 * len(ROBOTS), 4.2), sharey=True)
    for ax, robot in zip(axes, ROBOTS):
        shown = [r for r in rows if robot in r["robots"]]
        points = [(r["robots"][robot]["commands_per_drive"], r["robots"][robot]["clean_success_rate"]) for r in shown]
        for r, (c, s) in zip(shown, points):
            before = r["arm"].startswith("before")
            ax.scatter(
                c,
                s,
                s=40,
                zorder=3,
                label=r["arm"],
                facecolors="none" if before else colours[r["arm"]],
                edgecolors=colours[r["arm"]],
            )
        now = [p for r, p in zip(shown, points) if not r["arm"].startswith("before")]
        # lower is better in both: commands and the share not clean
        front = [now[i] for i in pareto_front({i: (c, 1.0 - s) for i, (c, s) in enumerate(now)})]
        ax.plot([p[0] for p in front], [p[1] for p in front], "k--", lw=1, zorder=2, drawstyle="steps-post")
        # a ring, so that a front of one point shows too
        ax.scatter([p[0] for p in front], [p[1] for p in front], s=150, facecolors="none", edgecolors="k", lw=1,
                   zorder=4, label="on the Pareto front")  # fmt: skip
        ax.axhline(0.95, color="grey", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_xticks([5, 10, 20, 50])
        ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("commands per drive (energy)")
        ax.set_title(f"robot `{robot}`, 128 drives per point", fontsize=10)
    axes[0].set_ylabel("clean success on the robot")
    handles, labels = axes[0].get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    fig.legend(unique.values(), unique.keys(), loc="lower center", ncol=min(6, len(unique)), fontsize=8)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--arms", nargs="+", choices=sorted({*ARMS, *GUARDED}), default=[], help="arms to train and drive"
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1], help="training seeds (default: 0 1)")
    parser.add_argument("--report", action="store_true", help="write results/screen.md and screen.png")
    parser.add_argument("--before", action="store_true", help="drive the policies of the env's previous step")
    args = parser.parse_args(argv)
    for arm in BEFORE if args.before else ():
        run_before(arm)
    for arm in args.arms:
        for seed in args.seeds:
            run_arm(arm, seed)
    if args.report or not (args.arms or args.before):
        print(report())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
