"""One policy's drives on the robot beside its drives in its own model's env, from the same starts:
where the model and the robot part.

    python -m experiments.robot.compare --run runs/robot/moseac-1 [--run runs/robot/moseac-2] \\
        [--robot default|shifted|FILE] [--seed 3] --out experiments/robot/results/compare.png

For each goal one start near the paper's: the robot's drive (the one loop every robot figure uses,
`policy_drives.drive_one`, its true path) and the env's (the run's env with its dynamics model,
stepped closed loop by the same policy from the same pose, each step drawn along the arc it drives).
Each robot path is marked where it first lies more than PART_M from the env's path. One panel per
run: the workflow's first round and its last.
"""

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs.dynamics_pipeline import robot_sim
from envs.dynamics_pipeline.policy_drives import drive_one
from envs.limo.arc import WHEELBASE_M
from envs.limo.env import arc_points
from experiments.paper.fidelity import _RobotUnits, load_policy
from experiments.robot.ros_loop import starts

PART_M = 0.05


def env_drive(env, act, goal_index: int, start, max_steps: int):
    """The policy closed loop in the env from `start` (x, y, heading): (points along the driven
    arcs, clean success by the env's rules)."""
    state = env.reset_to_goal(jax.random.PRNGKey(0), goal_index)
    limo = state.pipeline_state
    pose = limo.pose.replace(x=jnp.float32(start[0]), y=jnp.float32(start[1]), theta=jnp.float32(start[2]))
    limo = limo.replace(pose=pose)
    state = state.replace(pipeline_state=limo, obs=env.observe(limo))
    step = jax.jit(env.step)
    points, success = [np.array(start[:2], np.float64)], False
    for _ in range(max_steps):
        before = state.pipeline_state.pose
        action = act(state.obs[None])[0]
        state = step(state, action)
        after = state.pipeline_state.pose
        length = float(after.v) * float(state.metrics["duration"])
        turn = length * np.tan(float(np.clip(action[-1], -1.0, 1.0))) / WHEELBASE_M
        arc = np.asarray(arc_points(jnp.stack([before.x, before.y]), before.theta, length, turn, 8))
        points += list(arc[1:])
        if bool(state.done):
            success = bool(state.metrics["success"])
            break
    return np.asarray(points), success


def parting(robot_path: np.ndarray, env_path: np.ndarray, threshold: float = PART_M):
    """The first robot point farther than threshold from every piece of the env's path, or None."""
    a, b = env_path[:-1], env_path[1:]
    ab = b - a
    for p in robot_path:
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
        if np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)) > threshold:
            return p
    return None


def compare(run_dir, robot="default", seed: int = 3) -> list:
    config, env, meta, act = load_policy(Path(run_dir))
    robot_params = robot_sim.load_robot(robot)
    policy, rng = _RobotUnits(act, meta), np.random.default_rng(seed)
    drives = []
    for g, start in enumerate(starts(env.arena, env.num_goals, seed)):
        goal = np.asarray(env.goals, np.float64)[g]
        on_robot = drive_one(policy, goal, rng, robot_params, env.arena, env.config.max_steps, start=start)
        in_env, env_clean = env_drive(env, act, g, start, env.config.max_steps)
        robot_path = np.asarray(on_robot.path)
        drives.append({"goal": goal, "robot": robot_path, "env": in_env, "robot_clean": on_robot.clean,
                       "env_clean": env_clean, "parts_at": parting(robot_path, in_env)})  # fmt: skip
    return drives


def picture(panels: list, path: Path, arena) -> None:
    """panels: (title, drives) each: the map, per drive the robot path solid and the env's dashed in
    one colour, an x where they part."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 6.2), squeeze=False)
    for ax, (title, drives) in zip(axes[0], panels):
        ax.add_patch(Polygon(np.asarray(arena.boundary), closed=True, fill=False, edgecolor="black", lw=2))
        for region in arena.region_polygons:
            ax.add_patch(Polygon(np.asarray(region), closed=True, facecolor="#fff3c4", edgecolor="#e0b000", lw=2))
        colours = plt.cm.tab10(np.linspace(0, 1, 10))
        for k, d in enumerate(drives):
            c = colours[k % 10]
            ax.plot(*d["robot"].T, "-", color=c, lw=2)
            ax.plot(*d["env"].T, "--", color=c, lw=1.2)
            ax.add_patch(Circle(d["goal"], 0.2, fill=False, edgecolor="grey", ls=":", lw=0.8))
            if d["parts_at"] is not None:
                ax.plot(*d["parts_at"], "x", color="red", ms=10, mew=2.5)
        robot_clean = sum(d["robot_clean"] for d in drives)
        env_clean = sum(d["env_clean"] for d in drives)
        parted = sum(d["parts_at"] is not None for d in drives)
        ax.set_title(f"{title}\nclean: robot {robot_clean}/{len(drives)}, env {env_clean}/{len(drives)}; "
                     f"parted by > {PART_M * 100:.0f} cm: {parted}", fontsize=9)  # fmt: skip
        ax.set_aspect("equal")
        (x0, y0), (x1, y1) = arena.bounds
        ax.set_xlim(x0 - 0.1, x1 + 0.1)
        ax.set_ylim(y0 - 0.1, y1 + 0.1)
    fig.text(0.5, 0.01, "solid: the robot's true path; dashed: the model's env from the same start;\n"
             "x: where they first part", ha="center", fontsize=9)  # fmt: skip
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", action="append", required=True, help="a run folder (give it twice: first, last)")
    parser.add_argument("--robot", default="default", help="default, shifted or a robot file")
    parser.add_argument("--seed", type=int, default=3, help="seed of the starts and the tracker's noise")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    args = parser.parse_args(argv)
    panels = [(f"{run} on `{args.robot}`", compare(run, args.robot, args.seed)) for run in args.run]
    _, env, _, _ = load_policy(Path(args.run[0]))
    picture(panels, args.out, env.arena)
    for title, drives in panels:
        counts = {key: sum(bool(d[key]) for d in drives) for key in ("robot_clean", "env_clean")}
        print(title, {**counts, "parted": sum(d["parts_at"] is not None for d in drives)})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
