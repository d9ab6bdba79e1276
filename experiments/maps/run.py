"""Policies on arenas they never saw: one MOSEAC policy trained over many generated arenas against
the paper's single-map MOSEAC, both driven on the same held-out generated arenas.

    python -m experiments.maps.run              # write the map sets, train (or resume), evaluate
    python -m experiments.maps.run --analyze    # evaluate the finished policies only

The training set is TRAIN_COUNT arenas from seeds TRAIN_SEED..., the held-out set HELD_OUT_COUNT
from seeds 0...: disjoint seeds, so no held-out arena is a training one (each is checked by content
hash too). Both sets are written as map files under experiments/maps/ and committed, so the table
can be drawn again from a clone. The single-map policies are the paper comparison's MOSEAC seeds
(experiments/paper/sweeps/full/moseac, trained on the paper's map). Every policy meets the same
tasks: EVAL_TASKS_PER_GOAL tasks per goal of every held-out arena, from its start, judged by the
evaluation's rules (chord and arc). Results go to experiments/maps/results/.
"""

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from envs.limo import LimoEnv
from envs.limo.arena import ArenaError, load_arena, map_files, write_arena
from envs.limo.map_generator import generate_arenas
from vtsrl.algorithms import env_config
from vtsrl.checkpoint import write_json_atomic
from vtsrl.config import Config
from vtsrl.evaluation import make_evaluator, task_outcomes
from vtsrl.policy import actor_of, read_policy, unflatten
from vtsrl.trainer import train

HERE = Path(__file__).parent
TRAIN_DIR, HELD_OUT_DIR = HERE / "train", HERE / "held_out"
RUNS, RESULTS = HERE / "trained", HERE / "results"
TRAIN_COUNT, TRAIN_SEED = 40, 1000
HELD_OUT_COUNT, HELD_OUT_SEED = 20, 0
EVAL_TASKS_PER_GOAL = 5
EVAL_SEED = 2024
# A goal per map is a handful of drives for the planner's demonstrations: 40 maps' worth of the
# single map's 32 per goal would not fit in memory.
TRAINING = dict(algo="moseac", maps=(str(TRAIN_DIR.relative_to(HERE.parents[1])),), demo_tasks_per_goal=4)
TOTAL_STEPS = 300_000
SINGLE_MAP_POLICIES = HERE.parent / "paper" / "sweeps" / "full" / "moseac" / "policies"


def write_map_sets() -> None:
    """The training and held-out arenas as files; an existing file must hold the same arena."""
    for folder, count, seed in ((TRAIN_DIR, TRAIN_COUNT, TRAIN_SEED), (HELD_OUT_DIR, HELD_OUT_COUNT, HELD_OUT_SEED)):
        folder.mkdir(parents=True, exist_ok=True)
        for arena in generate_arenas(count, seed):
            path = folder / f"{arena.name}.json"
            if path.exists():
                if load_arena(path).content_hash() != arena.content_hash():
                    raise ArenaError(f"{path} is not the arena seed {arena.name} generates: restore it or remove it")
                continue
            write_arena(path, arena)
    seen = {load_arena(p).content_hash() for p in map_files((str(TRAIN_DIR),))}
    shared = [p for p in map_files((str(HELD_OUT_DIR),)) if load_arena(p).content_hash() in seen]
    if shared:
        raise ArenaError(f"held-out arenas {shared} are also in the training set")


def train_many_maps(seed: int = 0) -> Path:

    run_dir = RUNS / f"many_maps-s{seed}"
    if (run_dir / "policy.npz").exists():
        print(f"{run_dir}: finished earlier")
        return run_dir
    config = Config(**TRAINING, seed=seed, total_steps=TOTAL_STEPS)
    resume = (run_dir / "checkpoints").exists()
    print(f"{run_dir}: {'resuming' if resume else 'training'} over {len(map_files(config.maps))} arenas", flush=True)
    started = time.perf_counter()
    train(config, run_dir=run_dir, resume=resume)
    seconds = time.perf_counter() - started
    timing = run_dir / "timing.json"
    earlier = json.loads(timing.read_text())["seconds"] if timing.exists() else 0.0
    write_json_atomic(timing, {"seconds": earlier + seconds})
    return run_dir


def held_out_env() -> LimoEnv:
    """The evaluation env over every held-out arena (the training default's rules)."""
    return LimoEnv(env_config(Config(maps=(str(HELD_OUT_DIR),))))


def evaluate_policy(path: Path, env: LimoEnv) -> dict:
    """Per-task arrays of the policy file on EVAL_TASKS_PER_GOAL tasks per held-out goal."""
    flat, meta = read_policy(path)
    actor = actor_of(meta)
    params = jax.tree.map(jax.numpy.asarray, unflatten(flat))
    evaluate = jax.jit(make_evaluator(env, actor, EVAL_SEED, EVAL_TASKS_PER_GOAL * env.num_goals))
    return {k: np.asarray(v) for k, v in evaluate(params).items()}


def per_map(per_task: dict, env: LimoEnv) -> dict:
    """{arena name: clean success}, the overall rate, and energy (actions) and time per clean task."""
    clean = task_outcomes(per_task)["clean"]
    task_map = env.goal_maps[per_task["goal_index"]]
    rates = {a.name: float(clean[task_map == k].mean()) for k, a in enumerate(env.arenas)}
    return {
        "clean_success": float(clean.mean()),
        "per_map": rates,
        "tasks": int(clean.size),
        "energy_mean": float(np.mean(per_task["steps"][clean])) if clean.any() else float("nan"),
        "time_mean": float(np.mean(per_task["time"][clean])) if clean.any() else float("nan"),
    }


def analyze() -> dict:
    env = held_out_env()
    policies = {"many maps, seed 0": RUNS / "many_maps-s0" / "policy.npz"}
    for k, path in enumerate(sorted(SINGLE_MAP_POLICIES.glob("run-00[0-2].npz"))):
        policies[f"paper's map, seed {k}"] = path
    results = {}
    for label, path in policies.items():
        if not path.exists():
            print(f"{label}: no policy yet ({path})")
            continue
        results[label] = per_map(evaluate_policy(path, env), env)
        print(f"{label}: clean success {results[label]['clean_success']:.3f} on {results[label]['tasks']} tasks")
    RESULTS.mkdir(parents=True, exist_ok=True)
    write_json_atomic(RESULTS / "held_out.json", results)
    (RESULTS / "held_out.md").write_text(table(results, env))
    return results


def table(results: dict, env: LimoEnv) -> str:
    labels = list(results)
    lines = [
        "# Clean success on held-out arenas",
        "",
        f"{len(env.arenas)} generated arenas (seeds {HELD_OUT_SEED}-{HELD_OUT_SEED + HELD_OUT_COUNT - 1}), "
        f"{EVAL_TASKS_PER_GOAL} tasks per goal from each arena's start; clean = reached without touching a line "
        "(chord and arc). Command: `python -m experiments.maps.run`.",
        "",
        "| arena | goals | " + " | ".join(labels) + " |",
        "|---|---|" + "---|" * len(labels),
    ]
    for arena in sorted(env.arenas, key=lambda a: (len(a.name), a.name)):  # generated-2 before generated-10
        row = [f"{results[label]['per_map'][arena.name]:.2f}" for label in labels]
        lines.append(f"| {arena.name} | {len(arena.goals)} | " + " | ".join(row) + " |")
    overall = [f"**{results[label]['clean_success']:.3f}**" for label in labels]
    lines.append(f"| **all** | {env.num_goals} | " + " | ".join(overall) + " |")
    if all("energy_mean" in results[label] for label in labels):
        energy = [f"{results[label]['energy_mean']:.2f} / {results[label]['time_mean']:.2f} s" for label in labels]
        lines.append("| actions / time per clean task | | " + " | ".join(energy) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--analyze", action="store_true", help="evaluate the finished policies only")
    args = parser.parse_args(argv)
    write_map_sets()
    if not args.analyze:
        train_many_maps()
    analyze()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
