"""`python -m train export --run runs/<run> [--policy best]`: the trained policy as `policy.onnx`
(`policy_best.onnx` for the best evaluated one), verified against JAX (vtsrl.onnx_export)."""

import argparse
import sys
from pathlib import Path

from vtsrl.onnx_export import (
    POLICIES,
    TOLERANCE,
    ExportError,
    VerificationError,
    export_run,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vtsrl export", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--run", type=Path, required=True, help="run folder, runs/<algo>-<time>")
    parser.add_argument(
        "--policy",
        choices=sorted(POLICIES),
        default="final",
        help=f"which policy: final ({POLICIES['final'][0]}, the end of training) or best "
        f"({POLICIES['best'][0]}, the best evaluation so far) (default: final)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"output file (default: RUN/{POLICIES['final'][1]}, or RUN/{POLICIES['best'][1]} with --policy best)",
    )
    parser.add_argument("--verify-only", action="store_true", help="verify an existing export, write nothing")
    parser.add_argument("--observations", type=int, default=1024, help="rollout observations to compare on")
    parser.add_argument("--tolerance", type=float, default=TOLERANCE, help="max abs difference allowed")
    parser.add_argument("--latency-calls", type=int, default=1000, help="batch-1 calls to time (0: skip)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the verification rollouts")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.observations < 1000:
        parser.error("--observations must be >= 1000")
    try:
        export_run(
            args.run,
            args.out,
            args.verify_only,
            args.observations,
            args.tolerance,
            args.latency_calls,
            args.seed,
            policy_file=POLICIES[args.policy][0],
        )
    except VerificationError as error:
        print(f"export FAILED verification: {error}", file=sys.stderr)
        return 1
    except ExportError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # a full disk: the file is replaced whole or not at all
        print(
            f"error: writing {error.filename or 'the ONNX file'} failed ({error.strerror or error}); an earlier "
            "export there is intact. Free the space and export again",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
