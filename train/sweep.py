"""`python -m train sweep`: train every (value, seed) pair of one hyperparameter as one vmapped program.

  python -m train sweep --field psi --values 1e-5 3e-5 1e-4 3e-4 1e-3 --seeds 3 [--steps N] [any Config flag]

Seeds are --seed, --seed + 1, ...; every other Config field is a flag as in `train`. The table,
plots and best value land in the sweep folder (default runs/sweep-<time>/).
"""

import argparse
import sys
from pathlib import Path

from train.cli import add_config_flags, config_from_args
from vtsrl.checkpoint import CheckpointDamaged, CheckpointMismatch
from vtsrl.config import SWEEPABLE
from vtsrl.sweep import Sweep, check_field, parse_value, plan_sweep, run_configs, run_sweep


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vtsrl sweep", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--field", required=True, help=f"the hyperparameter to sweep: {', '.join(SWEEPABLE)}")
    parser.add_argument(
        "--values", nargs="+", required=True, metavar="V", help="its values (alpha_max also takes none: no cap)"
    )
    parser.add_argument("--seeds", type=int, default=1, help="seeds per value, from --seed on (default: 1)")
    parser.add_argument("--run-dir", type=Path, default=None, help="sweep folder (default: runs/sweep-<time>)")
    parser.add_argument("--resume", action="store_true", help="continue the sweep in --run-dir from its checkpoint")
    parser.add_argument("--minutes", type=float, default=None, help="stop after this much wall-clock (checkpointed)")
    parser.add_argument(
        "--memory-mib",
        type=float,
        default=None,
        help="memory the stacked carries may use (default: what the device has free)",
    )
    parser.add_argument(
        "--plan",
        action="store_true",
        help="print how the runs are grouped to fit memory (the compiled programs' own peak) and stop: "
        "nothing trained, nothing written",
    )
    add_config_flags(parser)
    return parser


def main(argv=None) -> int:
    args = _parser().parse_args(argv)

    def fail(message):
        print(f"error: {message}", file=sys.stderr)
        return 2

    try:
        check_field(args.field)
        if getattr(args, args.field) is not None:
            return fail(f"--{args.field.replace('_', '-')} is the swept field: give its values with --values")
        if args.seeds < 1:
            return fail("--seeds must be >= 1")
        if args.resume and not args.run_dir:
            return fail("--resume needs --run-dir (the sweep folder to continue)")
        config = config_from_args(args)
        sweep = Sweep(
            args.field, [parse_value(args.field, v) for v in args.values], range(config.seed, config.seed + args.seeds)
        )
        run_configs(config, sweep)  # every value valid for its field
    except ValueError as error:
        return fail(error)
    budget = int(args.memory_mib * 2**20) if args.memory_mib else None
    if args.plan:
        try:
            plan_sweep(config, sweep, budget)
        except MemoryError as error:
            return fail(error)
        return 0
    try:
        result = run_sweep(
            config,
            sweep,
            run_dir=args.run_dir,
            resume=args.resume,
            max_seconds=args.minutes * 60 if args.minutes else None,
            memory_budget=budget,
        )
    except (CheckpointMismatch, CheckpointDamaged, MemoryError, FileExistsError, FileNotFoundError) as error:
        return fail(error)
    print(f"sweep folder: {result.run_dir}")
    if result.best is None:
        print(f"incomplete: continue with --resume --run-dir {result.run_dir}")
    print(f"wall-clock: {result.wall_seconds:.0f} s")
    return 130 if result.interrupted else 0


if __name__ == "__main__":
    raise SystemExit(main())
