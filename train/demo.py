"""`make demo`: the map-aware planner, or a run's policy, driven from the paper's start to each of
the 8 goals, drawn on one map (`python -m train demo [--run runs/<run>]`)."""

from pathlib import Path

from envs.limo import LimoEnv
from envs.limo.render import render_paths
from vtsrl.algorithms import env_config
from vtsrl.config import Config
from vtsrl.evaluation import goal_paths
from vtsrl.networks import deterministic_action
from vtsrl.onnx_evaluation import run_config
from vtsrl.onnx_export import load_run
from vtsrl.planner import make_planner
from vtsrl.policy import BEST_POLICY_FILE, POLICY_FILE, actor_of, unflatten


def run_demo(out_path="runs/demo.png", run=None, policy_file: str = BEST_POLICY_FILE, seed: int = 0, map_name=None):
    """Draw the drives and return (the PNG's path, the per-goal paths); the planner drives on
    `map_name` (default: the paper's), a run's policy on the map it was trained on."""

    if run is None:
        env = LimoEnv(env_config(Config(**({} if map_name is None else {"map": map_name}))))
        paths = goal_paths(env, make_planner(env), None, seed)
        name = "map-aware planner"
    else:
        run = Path(run)
        if not (run / policy_file).exists():
            policy_file = POLICY_FILE
        config = run_config(run)
        env = LimoEnv(env_config(config))
        flat, meta = load_run(run, policy_file)
        actor = actor_of(meta)
        paths = goal_paths(env, lambda p, s: deterministic_action(actor.apply(p, s.obs)[0]), unflatten(flat), seed)
        name = f"{config.algo} ({run.name}, {policy_file})"
    clean = sum(p["clean"] for p in paths)
    actions = sum(len(p["durations"]) for p in paths)
    seconds = sum(float(p["durations"].sum()) for p in paths)
    title = f"{name}: {clean}/{len(paths)} goals clean, {actions} actions, {seconds:.1f} s in all"
    cfg = env.config
    return render_paths(
        out_path, paths, cfg.d_min, cfg.d_max, title, env.goals, env.config.goal_radius, arena=env.arena
    ), paths
