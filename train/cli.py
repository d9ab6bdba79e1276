"""`vtsrl <command>`: the command line of vtsrl (`python -m vtsrl` and `python -m train` are the same).

train      train MOSEAC, SEAC or SAC (every Config field is a flag; see `train --help`)
demo       draw the map-aware planner (or a run's policy) driving to all 8 goals
demos      save the planner's demonstrations (or --evaluate the planner beside the learners)
maps       write random arenas that pass the map checks (docs/maps.md)
dynamics   generate robot data, fit / fine-tune / import the Transformer dynamics model
sweep      many (psi, seed) runs as one compiled, vmapped program
export     the trained policy to ONNX, verified against JAX

Each command imports what it runs when it runs (the function-local imports below), so `--help` and a
mistyped flag do not wait for the learner, the env and the dynamics pipeline to load.
"""

import argparse
import dataclasses
import sys
import typing
from pathlib import Path
from typing import Optional

from vtsrl.config import Config
from vtsrl.policy import BEST_POLICY_FILE, POLICY_FILE
from vtsrl.run_files import RunFolderError, read_run_config

_ALIASES = {"num_envs": ["--envs"], "total_steps": ["--steps"]}


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


class _Unset:
    """A flag given as none/off/inf: None is already argparse's 'not given', so it needs its own value."""

    def __repr__(self):
        return "none"


NO_VALUE = _Unset()


def _parse_optional_float(text: str):
    return NO_VALUE if text.lower() in ("none", "off", "inf") else float(text)


def _parse_sizes(text: str):
    return tuple(int(t) for t in text.replace(",", " ").split())


def _parse_names(text: str):
    return tuple(t.strip() for t in text.split(",") if t.strip())


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per Config field, typed from the field's default, defaulting to 'not given'; its help
    is the field's meaning, its allowed values and its default."""
    from vtsrl.config import LEARNER_LINE_CLEARANCE, PRESETS, SWEEPABLE, allowed_values

    parser.add_argument(
        "--preset",
        default="default",
        choices=sorted(PRESETS),
        help="field values applied before the flags: 'paper' is the MOSEAC paper's literal reward and 256x3 "
        "networks, 'shortcut' the default before clean success was learned (it drives through the regions) "
        "(default: default)",
    )
    allowed = allowed_values()
    defaults = Config()
    hints = typing.get_type_hints(Config)
    for field in dataclasses.fields(Config):
        default = getattr(defaults, field.name)
        hint = hints[field.name]
        if field.name == "hidden_sizes":
            kind, shown = _parse_sizes, " ".join(map(str, default))
        elif field.name == "maps":
            kind, shown = _parse_names, "none: the one --map"
        elif field.name == "line_clearance":
            kind = float
            shown = "the learner's: " + ", ".join(f"{a} {c:g}" for a, c in LEARNER_LINE_CLEARANCE.items())
        elif typing.get_origin(hint) is typing.Union:  # Optional[float]
            kind, shown = _parse_optional_float, f"{default}; none, off or inf: no limit"
        elif isinstance(default, bool):
            kind, shown = (lambda t: t.lower() in ("1", "true", "yes")), f"{default}; true or false"
        else:
            kind, shown = type(default), default
        parser.add_argument(
            _flag(field.name),
            *_ALIASES.get(field.name, []),
            dest=field.name,
            type=kind,
            default=None,
            metavar=field.type if isinstance(field.type, str) else None,
            help=f"{field.metadata['help']}."
            + (f" Allowed: {allowed[field.name]}." if field.name in allowed else "")
            + (" Sweepable." if field.name in SWEEPABLE else "")
            + f" (default: {shown})",
        )


def config_from_args(args: argparse.Namespace, run_config: Optional[dict] = None) -> Config:
    """The preset with the given flags over it; or, when resuming, the run's own config with the
    given flags over it (a flag that changes the compiled program is then refused by the checkpoint)."""
    from vtsrl.config import config_from_dict, preset_config

    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(Config) if getattr(args, f.name) is not None}
    given = {name: None if value is NO_VALUE else value for name, value in given.items()}
    if run_config is not None:
        return config_from_dict({**run_config, **given})
    return preset_config(getattr(args, "preset", "default"), **given)


def resumed_run_config(run_dir) -> dict:
    """The config.json a run folder was started with (what --resume continues)."""
    try:
        return read_run_config(run_dir)
    except RunFolderError as error:
        raise ValueError(f"--resume: {error}") from error


def init_distributed(args) -> bool:
    """jax.distributed.initialize() before any learner is built, when a multi-host flag was given
    (--distributed alone: auto-detected cluster, e.g. SLURM, Open MPI, Cloud TPU). True if called."""
    explicit = {
        "coordinator_address": args.coordinator,
        "num_processes": args.num_processes,
        "process_id": args.process_id,
    }
    if not (args.distributed or any(v is not None for v in explicit.values())):
        return False
    import jax

    jax.distributed.initialize(**{k: v for k, v in explicit.items() if v is not None})
    return True


def _train(args) -> int:
    from vtsrl.trainer import train

    if args.resume and not args.run_dir:
        print("error: --resume needs --run-dir (the run folder to continue)", file=sys.stderr)
        return 2
    try:
        config = config_from_args(args, resumed_run_config(args.run_dir) if args.resume else None)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if init_distributed(args) and not args.run_dir:
        print(
            "error: on several hosts give --run-dir, a folder every host sees (the default name has the time "
            "in it, which differs between hosts)",
            file=sys.stderr,
        )
        return 2
    max_seconds = args.minutes * 60 if args.minutes else None
    from envs.limo.dynamics_models import DynamicsFileError
    from vtsrl.checkpoint import CheckpointDamaged, CheckpointMismatch
    from vtsrl.demonstrations import DemonstrationError
    from vtsrl.trainer import RunExists

    try:
        result = train(
            config,
            run_dir=args.run_dir,
            resume=args.resume,
            max_seconds=max_seconds,
            target_success=args.target_success,
        )
    except (
        DemonstrationError,
        RunExists,
        CheckpointMismatch,
        CheckpointDamaged,
        DynamicsFileError,
        FileNotFoundError,
    ) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # a full disk or a lost mount: say what failed and that nothing earlier did
        where = args.run_dir or "runs/<algo>-<time>"
        print(
            f"error: writing {error.filename or 'a file'} failed ({error.strerror or error}); the files written "
            f"before it are intact (each is replaced whole or not at all). Free the space, then continue with "
            f"`python -m train train --run-dir {where} --resume`",
            file=sys.stderr,
        )
        return 1
    ev = result.evaluation or {}
    print(f"run folder: {result.run_dir}")
    if ev:
        per_goal = ", ".join(f"{g}: {v['clean_success']:.2f}" for g, v in ev["per_goal"].items())
        print(
            f"evaluation on {ev['tasks']} tasks: clean success {ev['clean_success_rate']:.2%} (plain success "
            f"{ev['plain_success_rate']:.2%}), energy {ev['energy_mean']:.2f} actions/task, time "
            f"{ev['time_mean']:.3f} s/task over the clean successes, return {ev['return_mean']:.1f}"
        )
        if not config.maps:  # over many maps the goals are hundreds: eval.json holds them
            print(f"per-goal clean success: {per_goal}")
    print(f"wall-clock: {result.wall_seconds:.0f} s")
    return 130 if result.interrupted else 0


def _demo(args) -> int:
    from train.demo import run_demo

    path, paths = run_demo(args.out, args.run, args.policy_file, args.seed, args.map)
    for p in paths:
        print(
            f"goal {tuple(float(v) for v in p['goal'])}: clean {p['clean']}, reached {p['success']}, "
            f"{len(p['durations'])} actions, {p['durations'].sum():.2f} s"
        )
    print(f"wrote {path}")
    return 0


def _maps(args) -> int:
    from envs.limo.arena import write_arena
    from envs.limo.map_generator import generate_arenas

    if args.count < 1:
        raise SystemExit(f"--count {args.count}: allowed: >= 1")
    arenas = generate_arenas(args.count, args.seed)
    paths = [args.out / f"{a.name}.json" for a in arenas]
    existing = [str(p) for p in paths if p.exists()]
    if existing:  # never overwrite: a map may hold a finished run's held-out set
        raise SystemExit(f"refusing to overwrite {len(existing)} map file(s), e.g. {existing[0]}; choose another --out")
    args.out.mkdir(parents=True, exist_ok=True)
    for arena, path in zip(arenas, paths):
        write_arena(path, arena)
        (x0, y0), (x1, y1) = arena.bounds
        print(f"{path}: {x1 - x0:.2f} x {y1 - y0:.2f} m, {len(arena.regions)} regions, {len(arena.goals)} goals")
    return 0


def _demos(args) -> int:
    """Generate the planner's demonstrations for a config's env and save them, or evaluate the
    planner on the evaluation tasks (--evaluate)."""
    from envs.limo import LimoEnv
    from vtsrl import demonstrations
    from vtsrl.algorithms import env_config

    try:
        config = config_from_args(args)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    env = LimoEnv(env_config(config))
    if args.evaluate:
        from vtsrl.planner import evaluate_planner

        ev = evaluate_planner(env, config.eval_seed, config.eval_tasks)
        print(
            f"map-aware planner on {ev['tasks']} evaluation tasks: clean success {ev['clean_success_rate']:.2%} "
            f"(plain {ev['plain_success_rate']:.2%}), energy {ev['energy_mean']:.2f} ± {ev['energy_std']:.2f} "
            f"actions/task, time {ev['time_mean']:.3f} ± {ev['time_std']:.3f} s/task"
        )
        return 0
    if args.out.exists():
        print(f"error: {args.out} exists; give another --out (a finished file is never replaced)", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = demonstrations.generate(
        env, demonstrations.seed_key(config.seed), config.demo_tasks_per_goal, config.demo_explore_share
    )
    demonstrations.save(args.out, rows, env)
    ends = int((rows.terminal > 0).sum())
    print(
        f"wrote {args.out}: {rows.obs.shape[0]} rows from {ends} clean drives "
        f"({config.demo_tasks_per_goal} tried per goal); use it with --demonstrations {args.out}"
    )
    return 0


# Subcommands with their own parsers: everything after the name goes to their main(argv).
DELEGATED = {
    "dynamics": ("train.dynamics", "robot data, Transformer fitting, fine-tuning, torch import"),
    "sweep": ("train.sweep", "train many (value, seed) pairs as one compiled, vmapped program"),
    "export": ("train.export", "export a run's policy to ONNX and verify it"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vtsrl", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train MOSEAC, SEAC or SAC")
    add_config_flags(train)
    train.add_argument("--run-dir", type=Path, default=None, help="run folder (default: runs/<algo>-<time>)")
    train.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its checkpoint")
    train.add_argument("--minutes", type=float, default=None, help="stop after this much wall-clock (checkpointed)")
    train.add_argument(
        "--target-success",
        type=float,
        default=None,
        help="stop once an evaluation reaches this success rate with every goal >= 0.75",
    )
    multihost = train.add_argument_group("several hosts (run the same command on each; see README, Many devices)")
    multihost.add_argument(
        "--distributed",
        action="store_true",
        help="call jax.distributed.initialize() first (auto-detects SLURM, Open MPI, Cloud TPU)",
    )
    multihost.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="address of process 0's coordinator (implies --distributed)",
    )
    multihost.add_argument("--num-processes", type=int, default=None, help="processes in all (implies --distributed)")
    multihost.add_argument("--process-id", type=int, default=None, help="this process, 0..N-1 (implies --distributed)")
    train.set_defaults(handler=_train)

    demo = sub.add_parser("demo", help="draw the map-aware planner (or a run's policy) driving to all 8 goals to a PNG")
    demo.add_argument("--out", default="runs/demo.png", help="the PNG to write (default: runs/demo.png)")
    demo.add_argument("--run", type=Path, default=None, help="a run folder: draw its policy instead of the planner")
    demo.add_argument(
        "--policy-file",
        default=BEST_POLICY_FILE,
        help=f"the run's policy file (default: {BEST_POLICY_FILE}, else {POLICY_FILE})",
    )
    demo.add_argument("--seed", type=int, default=0, help="start noise of the drives")
    demo.add_argument(
        "--map", default=None, help="the planner's arena: a bundled map's name or a map file (default: paper)"
    )
    demo.set_defaults(handler=_demo)

    maps = sub.add_parser("maps", help="write random arenas that pass the map checks (training or held-out sets)")
    maps.add_argument("--count", type=int, default=20, help="arenas to write (default: 20)")
    maps.add_argument("--seed", type=int, default=0, help="seed of the first; the others take the next seeds")
    maps.add_argument("--out", type=Path, default=Path("maps/generated"), help="folder (default: maps/generated)")
    maps.set_defaults(handler=_maps)

    demos = sub.add_parser(
        "demos",
        help="save the map-aware planner's demonstrations for a config's env, or evaluate the planner (--evaluate)",
    )
    add_config_flags(demos)
    demos.add_argument(
        "--out",
        type=Path,
        default=Path("runs/demonstrations.npz"),
        help="the demonstrations file to write; an existing one is kept (default: runs/demonstrations.npz)",
    )
    demos.add_argument(
        "--evaluate",
        action="store_true",
        help="instead: the planner on the evaluation tasks (clean success, energy, time)",
    )
    demos.set_defaults(handler=_demos)

    for name, (_, help_text) in DELEGATED.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in DELEGATED:
        import importlib

        return importlib.import_module(DELEGATED[argv[0]][0]).main(argv[1:])
    args, rest = parser.parse_known_args(argv)
    if rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    return args.handler(args)
