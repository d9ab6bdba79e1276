"""`python -m train <subcommand>`: the command line of vtsrl."""

import argparse
import sys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train MOSEAC, SEAC or SAC")
    train.add_argument("--algo", default="moseac")
    args, _ = parser.parse_known_args(argv)
    if args.command == "train":
        print("vtsrl: the learner is not built yet (issue 4); `make train` does not train anything.",
              file=sys.stderr)
        return 2
    return 0
