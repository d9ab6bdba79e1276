"""`vtsrl dynamics <command>`: the robot's recordings and the learned dynamics models.

Commands:
  generate      simulate the ground-truth robot (default, shifted, or a robot file): a CSV or a ROS bag
  drive         an exported policy drives the simulated robot (the ROS node's controller); the drive
                recorded as a bag that fit / fine-tune / evaluate read as they are
  fit           train a Transformer from scratch on a recording (70/15/15 split), best epoch with orbax
  fine-tune     progressive unfreezing of a trained Transformer on another recording
  distill       train the MLP surrogate to match a Transformer's outputs
  import-torch  convert a state_dict of the authors' SimpleTransformer to our checkpoint
  evaluate      held-out position RMSE (mm) of a model and of the nominal model on a recording

A recording is a CSV (either layout), a ROS 2 bag folder or a ROS 1 .bag; several are pooled. The
recipes of the bundled models and the fine-tuning study: `python -m experiments.dynamics.studies`.
"""

import argparse
import json
import sys
from pathlib import Path

from envs.dynamics_pipeline import bags, dynamics_data, policy_drives, robot_sim
from envs.dynamics_pipeline.recipes import (
    BAG_STORAGE,
    distill_mlp,
    fine_tune_transformer,
    fit_transformer,
    generate_data,
    import_torch,
    nominal_rmse,
    read_data,
    rmse_of,
    splits,
)
from envs.limo.arena import resolve_arena
from envs.limo.dynamics_models import BUNDLED_MLP, BUNDLED_TRANSFORMER, load_variables
from vtsrl.controller import line_guard_problem
from vtsrl.onnx_policy import OnnxPolicy

ROBOTS = robot_sim.ROBOTS
# The commands whose --out is one new file or folder: a rerun from the shell history must not
# replace a recording or a fitted model.
WRITES_NEW_OUT = ("generate", "drive", "fit", "fine-tune", "distill", "import-torch")
DATA_HELP = (
    "the recording: a CSV, a ROS 2 bag folder (sqlite3 or mcap) or a ROS 1 .bag; several are pooled in their "
    "order, the last one's end held out"
)
SEED_HELP = "seed of the split and the initialisation (default: 0)"
ROBOT_HELP = (
    "the simulated robot: default, shifted (another floor and motor, for fine-tuning studies), or a JSON file "
    "of its floor patches and motor constants (docs/robot.md) (default: default)"
)
EPOCHS_HELP = "epochs at most; early stopping on validation (default: 200)"


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _data_flags(p) -> None:
    p.add_argument("--data", required=True, nargs="+", help=DATA_HELP)
    p.add_argument(
        "--pose-topic",
        default=bags.DEFAULT_POSE_TOPIC,
        help="a bag's pose topic: geometry_msgs/PoseStamped or nav_msgs/Odometry (default: %(default)s)",
    )
    p.add_argument(
        "--cmd-topic",
        default=bags.DEFAULT_CMD_TOPIC,
        help="a bag's command topic: geometry_msgs/Twist or TwistStamped, or ackermann_msgs/AckermannDrive or "
        "AckermannDriveStamped (default: %(default)s)",
    )


def _add_generate(sub) -> None:
    p = sub.add_parser("generate", help="simulated robot data to CSV or a ROS bag")
    p.add_argument("--rows", type=int, default=50_000, help="commands to simulate (default: 50000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the commands and the robot's noise (default: 0)")
    p.add_argument("--robot", default="default", help=ROBOT_HELP)
    p.add_argument(
        "--format",
        choices=("ours", "original", *BAG_STORAGE),
        default="ours",
        help="what to write: a CSV in our layout (ours) or the original code's (original), or a recorded bag: "
        "ros2 (a ROS 2 bag folder, sqlite3), mcap (a ROS 2 bag folder, mcap) or ros1 (a .bag), with the pose "
        f"on {bags.DEFAULT_POSE_TOPIC} and the commands on {bags.DEFAULT_CMD_TOPIC} (default: ours)",
    )
    p.add_argument("--out", required=True, help="the CSV file, bag folder or .bag to write")


def _add_drive(sub) -> None:
    p = sub.add_parser("drive", help="a policy.onnx drives the simulated robot; the drive recorded as a bag")
    p.add_argument("--policy", required=True, help="the exported policy (policy.onnx, from make export)")
    p.add_argument("--out", required=True, help="the bag to write: a new ROS 2 bag folder, or a new .bag for ros1")
    p.add_argument(
        "--format",
        choices=tuple(BAG_STORAGE),
        default="ros2",
        help="ros2 (a ROS 2 bag folder, sqlite3), mcap (a ROS 2 bag folder, mcap) or ros1 (a .bag) (default: ros2)",
    )
    p.add_argument("--robot", default="default", help=ROBOT_HELP)
    p.add_argument("--tasks-per-goal", type=int, default=4, help="drives to each of the map's goals (default: 4)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start poses and the tracker's noise (default: 0)")
    p.add_argument("--map", default="", help="the arena: a bundled name or a map file (default: the policy's map)")
    p.add_argument(
        "--line-guard",
        type=float,
        default=0.0,
        help="m: the controller cuts a hold short where its predicted arc comes within this of a line "
        "(vtsrl/controller.py, guarded_hold), for a policy that chooses its holds; allowed [0, 0.3], 0: off "
        "(default: 0)",
    )


def _add_models(sub) -> None:
    budget = "wall-clock budget: no epoch starts that would end after it (default: none)"
    p = sub.add_parser("fit", help="train a Transformer from scratch")
    _data_flags(p)
    p.add_argument("--out", required=True, help="orbax checkpoint directory (best validation epoch)")
    p.add_argument("--max-epochs", type=int, default=200, help=EPOCHS_HELP)
    p.add_argument("--max-minutes", type=float, default=None, help=budget)
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)

    p = sub.add_parser("fine-tune", help="progressive unfreezing on new data")
    p.add_argument("--init", required=True, help="checkpoint to start from (orbax dir or .msgpack)")
    _data_flags(p)
    p.add_argument("--out", required=True, help="the fine-tuned model: an orbax directory, or a .msgpack file")
    p.add_argument("--max-epochs-per-stage", type=int, default=200, help="epochs at most per unfreezing stage")
    p.add_argument("--max-minutes", type=float, default=None, help=f"of the whole fine-tune, a {budget}")
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)

    p = sub.add_parser("distill", help="train the MLP surrogate on a Transformer's outputs")
    p.add_argument("--teacher", required=True, help="the Transformer whose outputs the MLP learns")
    _data_flags(p)
    p.add_argument("--out", required=True, help="the MLP: an orbax directory, or a .msgpack file")
    p.add_argument("--max-epochs", type=int, default=200, help=EPOCHS_HELP)
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)

    p = sub.add_parser("import-torch", help="state_dict of the authors' SimpleTransformer -> checkpoint")
    p.add_argument("state_dict", help="the authors' saved torch state_dict (.pth)")
    p.add_argument("--out", required=True, help="orbax directory, or a .msgpack file")

    p = sub.add_parser("evaluate", help="position RMSE (mm) on a recording (CSV or ROS bag)")
    p.add_argument("--model", required=True, help="checkpoint path or 'transformer' / 'mlp' (bundled)")
    _data_flags(p)
    p.add_argument(
        "--split",
        choices=("all", "test"),
        default="test",
        help="rows to score: test (the held-out split a fit leaves out) or all (default: test)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vtsrl dynamics", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_generate(sub)
    _add_drive(sub)
    _add_models(sub)
    return parser


def generate_command(args) -> int:
    try:
        robot = robot_sim.load_robot(args.robot)
    except robot_sim.RobotError as error:
        return _fail(str(error))
    data = generate_data(args.rows, args.seed, robot, args.out, args.format)
    print(f"wrote {len(data)} rows to {args.out}")
    return 0


def drive_command(args) -> int:
    """`drive`: the figures of the drive printed as JSON; the bag written only if --out is new."""
    if args.tasks_per_goal < 1:
        return _fail(f"--tasks-per-goal {args.tasks_per_goal}; allowed: 1 or more")
    try:
        policy = OnnxPolicy(args.policy)
        if policy.trained_maps and not args.map:
            raise ValueError(f"{args.policy} was trained over {len(policy.trained_maps)} arenas: name one with --map")
        arena = resolve_arena(args.map or policy.map)
        robot = robot_sim.load_robot(args.robot)
    except (OSError, ValueError) as error:
        return _fail(str(error))
    problem = line_guard_problem(args.line_guard, policy.fixed_duration)
    if problem:
        return _fail(f"--line-guard {args.line_guard}{problem}")
    drives = policy_drives.drive_tasks(policy, args.tasks_per_goal, args.seed, robot, arena, line_guard=args.line_guard)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    policy_drives.write_drives(args.out, drives, storage=BAG_STORAGE[args.format])
    print(json.dumps({**policy_drives.summary(drives), "map": arena.name, "robot": args.robot, "bag": str(args.out)}))
    return 0


def fit_command(args) -> int:
    result, test = fit_transformer(args.data, args.out, args.max_epochs, args.seed, max_minutes=args.max_minutes)
    figures = {"epochs": result.epochs, "test_rmse_mm": rmse_of(result.variables, test)}
    print(json.dumps({**figures, "nominal_rmse_mm": nominal_rmse(test), "checkpoint": args.out}))
    return 0


def fine_tune_command(args) -> int:
    result, _, test = fine_tune_transformer(
        args.init, args.data, args.out, args.max_epochs_per_stage, args.seed, args.max_minutes
    )
    before = rmse_of(load_variables(args.init), test)
    figures = {"epochs": result.epochs, "test_rmse_mm_before": before, "test_rmse_mm": rmse_of(result.variables, test)}
    print(json.dumps({**figures, "nominal_rmse_mm": nominal_rmse(test), "checkpoint": args.out}))
    return 0


def distill_command(args) -> int:
    result, test = distill_mlp(args.teacher, args.data, args.out, args.max_epochs, args.seed)
    print(json.dumps({"epochs": result.epochs, "test_rmse_mm": rmse_of(result.variables, test)}))
    return 0


def import_command(args) -> int:
    import_torch(args.state_dict, args.out)
    print(f"wrote {args.out}")
    return 0


def evaluate_command(args) -> int:
    spec = {"transformer": BUNDLED_TRANSFORMER, "mlp": BUNDLED_MLP}.get(args.model, args.model)
    windows = splits(args.data)[2] if args.split == "test" else dynamics_data.make_windows(args.data)
    model = rmse_of(load_variables(spec), windows)
    print(json.dumps({"model_rmse_mm": model, "nominal_rmse_mm": nominal_rmse(windows), "windows": len(windows)}))
    return 0


COMMANDS = {
    "generate": generate_command,
    "drive": drive_command,
    "fit": fit_command,
    "fine-tune": fine_tune_command,
    "distill": distill_command,
    "import-torch": import_command,
    "evaluate": evaluate_command,
}


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command in WRITES_NEW_OUT and Path(args.out).exists():
        return _fail(f"--out {args.out} already exists: name a new one (nothing was written)")
    if hasattr(args, "pose_topic"):  # a recording given: read once, on the topics named
        try:
            args.data = read_data(args.data, args.pose_topic, args.cmd_topic)
        except (dynamics_data.DataError, OSError) as error:
            return _fail(str(error))
    return COMMANDS[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
