"""The deterministic policy of a run driven from the paper's start to each of the 8 goals, drawn on
the map with each step's duration as its colour (long actions in the open, short ones near lines).

    python -m experiments.learnability.trajectories runs/issue5/moseac-s0 --out experiments/learnability/results/trajectories-moseac.png
"""

import argparse
from pathlib import Path


def rollouts(run_dir: Path, policy_file: str = "policy.npz", seed: int = 0):
    """-> list over goals of dicts (xy (T+1, 2), durations (T,), success, line_steps)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from train.export import load_run
    from train.onnx_runner import run_config, run_eval_env
    from vtsrl.evaluation import advance_tasks, start_tasks
    from vtsrl.networks import Actor, deterministic_action
    from vtsrl.policy import unflatten

    config = run_config(run_dir)
    flat, meta = load_run(run_dir, policy_file)
    actor, params = Actor(tuple(meta["hidden_sizes"]), int(meta["action_size"])), unflatten(flat)
    env = run_eval_env(config)

    goals = jnp.arange(env.num_goals, dtype=jnp.int32)
    keys = jnp.stack([jax.random.PRNGKey(seed + g) for g in range(env.num_goals)])

    @jax.jit
    def drive():
        def body(tasks, _):
            action = deterministic_action(actor.apply(params, tasks.state.obs)[0])
            tasks = advance_tasks(env, tasks, action)
            pose = tasks.state.pipeline_state.pose
            return tasks, (pose.x, pose.y, tasks.time, tasks.line_steps)

        start = start_tasks(env, keys, goals)
        tasks, (x, y, time, line_steps) = jax.lax.scan(body, start, None, length=env.config.max_steps)
        return start.state.pipeline_state.pose, tasks, x, y, time, line_steps

    start, tasks, x, y, time, line_steps = jax.tree.map(np.asarray, drive())
    paths = []
    for g in range(env.num_goals):
        n = int(tasks.steps[g])  # a task's figures stop changing once it has ended
        paths.append({"goal": env.goals[g], "xy": np.stack([np.r_[start.x[g], x[:n, g]], np.r_[start.y[g], y[:n, g]]], 1),
                      "durations": np.diff(np.r_[0.0, time[:n, g]]), "success": bool(tasks.success[g] > 0),
                      "line_steps": int(tasks.line_steps[g])})
    return config, paths


def draw(config, paths, out: Path, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Polygon

    from envs.limo import map_data

    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    ax.add_patch(Polygon(np.asarray(map_data.OUTER_POLYGON), closed=True, fill=False, edgecolor="black", lw=2))
    for region in map_data.REGION_POLYGONS:
        ax.add_patch(Polygon(np.asarray(region), closed=True, facecolor="#fff3c4", edgecolor="#e0b000", lw=2))
    norm = plt.Normalize(config.d_min, config.d_max)
    for p in paths:
        xy = p["xy"]
        segments = np.stack([xy[:-1], xy[1:]], 1)
        lc = LineCollection(segments, cmap="viridis", norm=norm, linewidths=2.2)
        lc.set_array(p["durations"])
        ax.add_collection(lc)
        ax.plot(*xy[1:].T, ".", color="black", ms=3)
        marker = "o" if p["success"] else "x"
        ax.plot(*p["goal"], marker, color="tab:red", ms=9, mfc="none", mew=2)
    fig.colorbar(lc, ax=ax, label="duration of the action (s)")
    ax.set_xlim(-1.5, 1.5)
    ax.set_ylim(-1.5, 1.5)
    ax.set_aspect("equal")
    ax.set_title(title)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--policy", default="policy.npz")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    config, paths = rollouts(args.run, args.policy)
    solved = sum(p["success"] for p in paths)
    title = f"{config.algo} ({args.run.name}): {solved}/8 goals, {sum(len(p['durations']) for p in paths)} actions"
    draw(config, paths, args.out, title)
    for p in paths:
        print(f"goal {tuple(float(v) for v in p['goal'])}: success {p['success']}, {len(p['durations'])} actions, "
              f"{p['durations'].sum():.2f} s, {p['line_steps']} line steps")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
