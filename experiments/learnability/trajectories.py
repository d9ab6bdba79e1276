"""The deterministic policy of a run driven from the paper's start to each of the 8 goals, drawn on
the map with each step's duration as its colour (long actions in the open, short ones near lines).

    python -m experiments.learnability.trajectories runs/issue5/moseac-s0 --out experiments/learnability/results/trajectories-moseac.png
"""

import argparse
import json
from pathlib import Path


def rollouts(run_dir: Path, policy_file: str = "policy.npz", seed: int = 0):
    """-> list over goals of dicts (xy (T+1, 2), durations (T,), success, line_steps)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from envs.limo import LimoEnv
    from vtsrl.algorithms import env_config
    from vtsrl.config import config_from_dict
    from vtsrl.evaluation import evaluation_env
    from vtsrl.networks import Actor, deterministic_action
    from vtsrl.policy import read_policy, unflatten

    config = config_from_dict(json.loads((run_dir / "config.json").read_text())["config"])
    flat, meta = read_policy(run_dir / policy_file)
    actor, params = Actor(tuple(meta["hidden_sizes"]), int(meta["action_size"])), unflatten(flat)
    env = evaluation_env(LimoEnv(env_config(config)))

    @jax.jit
    def drive(key, goal_index):
        start = env.reset_to_goal(key, goal_index)

        def body(carry, _):
            state, ended = carry
            nxt = env.step(state, deterministic_action(actor.apply(params, state.obs)[0]))
            live = ~ended
            out = (nxt.pipeline_state.pose.x, nxt.pipeline_state.pose.y, nxt.metrics["duration"], live,
                   nxt.metrics["success"] * live, jnp.maximum(nxt.metrics["crossed_line"], nxt.metrics["in_region"]) * live)
            state = jax.tree.map(lambda a, b: jnp.where(live, a, b), nxt, state)
            return (state, ended | (nxt.done > 0)), out

        _, (x, y, d, live, success, line) = jax.lax.scan(body, (start, jnp.zeros((), bool)), None,
                                                          length=env.config.max_steps)
        return start.pipeline_state.pose.x, start.pipeline_state.pose.y, x, y, d, live, success, line

    paths = []
    for g in range(env.num_goals):
        x0, y0, x, y, d, live, success, line = [np.asarray(v) for v in drive(jax.random.PRNGKey(seed + g), g)]
        n = int(live.sum())
        paths.append({"goal": env.goals[g], "xy": np.stack([np.r_[x0, x[:n]], np.r_[y0, y[:n]]], 1),
                      "durations": d[:n], "success": bool(success.max() > 0), "line_steps": int(line.sum())})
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
