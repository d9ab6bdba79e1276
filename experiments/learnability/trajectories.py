"""The deterministic policy of a run driven from the paper's start to each of the 8 goals, drawn on
the map with each step's duration as its colour (long actions in the open, short ones near lines).

    python -m experiments.learnability.trajectories runs/moseac-s0 \
        --out experiments/learnability/results/trajectories-moseac.png
"""

import argparse
from pathlib import Path

from envs.limo import LimoEnv
from envs.limo.render import render_paths
from vtsrl.algorithms import env_config
from vtsrl.evaluation import goal_paths
from vtsrl.networks import deterministic_action
from vtsrl.onnx_evaluation import run_config
from vtsrl.onnx_export import load_run
from vtsrl.policy import POLICY_FILE, actor_of, unflatten


def rollouts(run_dir: Path, policy_file: str = POLICY_FILE, seed: int = 0):
    """-> (config, list over goals of dicts: xy (T+1, 2), durations (T,), clean, success, line_steps)."""

    config = run_config(run_dir)
    flat, meta = load_run(run_dir, policy_file)
    actor = actor_of(meta)
    env = LimoEnv(env_config(config))
    act = lambda params, state: deterministic_action(actor.apply(params, state.obs)[0])
    return config, goal_paths(env, act, unflatten(flat), seed)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--policy", default=POLICY_FILE)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    config, paths = rollouts(args.run, args.policy)
    clean = sum(p["clean"] for p in paths)
    title = f"{config.algo} ({args.run.name}): {clean}/8 goals clean, {sum(len(p['durations']) for p in paths)} actions"
    render_paths(args.out, paths, config.d_min, config.d_max, title)
    for p in paths:
        print(
            f"goal {tuple(float(v) for v in p['goal'])}: clean {p['clean']}, reached {p['success']}, "
            f"{len(p['durations'])} actions, {p['durations'].sum():.2f} s, {p['line_steps']} line steps"
        )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
