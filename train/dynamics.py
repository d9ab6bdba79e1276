"""`python -m train dynamics <command>`: data, fitting, fine-tuning, torch import and evaluation of
the learned dynamics models. The recipe behind the bundled models and the results table is in
experiments/dynamics/README.md.

Commands:
  generate      write a CSV or a ROS bag of the ground-truth robot simulator (default or shifted robot)
  fit           train a Transformer from scratch on a CSV (70/15/15 split), best epoch with orbax
  fine-tune     progressive unfreezing of a trained Transformer on another CSV
  distill       train the MLP surrogate to match a Transformer's outputs
  import-torch  convert a state_dict of the authors' SimpleTransformer to our checkpoint
  evaluate      held-out position RMSE (mm) of a model and of the nominal model on a CSV
  bundle        the recipe of the shipped models: data, fit, float16 export, distillation
  distill-bundled  the MLP step of that recipe alone, from the bundled Transformer
  shift-study   the fine-tuning comparison on the shifted robot: (a) none, (b) fine-tuned, (c) scratch
  drive         an exported policy drives the simulated robot (the ROS node's controller); the drive
                recorded as a bag that fit / fine-tune / evaluate read as they are

bundle, distill-bundled and shift-study write their models, data and results.json into a new folder
(`--out`, default runs/dynamics-<time>/). Only `--replace-committed` writes the bundled models that
every default run loads (envs/limo/assets/) and the committed experiments/dynamics/results.json.
"""

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from envs.dynamics_pipeline import bags, distill, dynamics_data, dynamics_fit, policy_drives, recording, robot_sim
from envs.dynamics_pipeline.model_files import save_variables
from envs.dynamics_pipeline.torch_import import convert_state_dict
from envs.limo import mlp_dynamics
from envs.limo.arena import resolve_arena
from envs.limo.dynamics_models import BUNDLED_MLP, BUNDLED_TRANSFORMER, load_variables, model_kind
from vtsrl.onnx_policy import OnnxPolicy

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "dynamics" / "results.json"
RESULTS_FILE = "results.json"
ROBOTS = robot_sim.ROBOTS


# Pieces ------------------------------------------------------------------------------------------


# generate's output formats: the two CSV layouts, and the recordings a user's robot makes
BAG_STORAGE = {"ros2": "sqlite3", "mcap": "mcap", "ros1": "ros1"}


def generate_data(rows: int, seed: int, robot="default", out=None, fmt: str = "ours"):
    """The ground-truth robot simulator's drives (`robot` a name, a robot file or RobotParams) as
    rows; written to `out` as a CSV of the rows (fmt "ours" or "original") or as the recorded bag
    (fmt "ros2", "mcap": a ROS 2 bag folder; "ros1": a .bag) that the dynamics commands read as a
    user's recording."""
    drive = robot_sim.generate_recording(rows, seed, robot_sim.load_robot(robot))
    data = recording.rows(drive, source="the simulated recording")
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        if fmt in BAG_STORAGE:
            bags.write_recording(out, drive, storage=BAG_STORAGE[fmt])
        else:
            dynamics_data.write_csv(out, data, fmt)
    return data


# The commands whose --out is one new file or folder: a rerun from the shell history must not
# replace a recording or a fitted model.
WRITES_NEW_OUT = ("generate", "drive", "fit", "fine-tune", "distill", "import-torch")


def drive_command(args) -> int:
    """`drive`: the figures of the drive printed as JSON; the bag written only if --out is new."""
    if args.tasks_per_goal < 1:
        print(f"error: --tasks-per-goal {args.tasks_per_goal}; allowed: 1 or more", file=sys.stderr)
        return 2
    try:
        policy = OnnxPolicy(args.policy)
        if policy.trained_maps and not args.map:
            raise ValueError(f"{args.policy} was trained over {len(policy.trained_maps)} arenas: name one with --map")
        arena = resolve_arena(args.map or policy.map)
        robot = robot_sim.load_robot(args.robot)
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    drives = policy_drives.drive_tasks(policy, args.tasks_per_goal, args.seed, robot, arena)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    policy_drives.write_drives(args.out, drives, storage=BAG_STORAGE[args.format])
    print(json.dumps({**policy_drives.summary(drives), "map": arena.name, "robot": args.robot, "bag": str(args.out)}))
    return 0


def splits(data):
    return dynamics_data.split(dynamics_data.make_windows(data))


def _data(path_or_data, pose_topic: str = bags.DEFAULT_POSE_TOPIC, cmd_topic: str = bags.DEFAULT_CMD_TOPIC):
    """Rows from a DynamicsData, a CSV (either layout), or a ROS bag (a ROS 2 bag folder or a ROS 1
    .bag, its pose and commands on these topics: envs.dynamics_pipeline.bags); a list of them pooled
    in its order (the last one's end is the held-out split)."""
    if isinstance(path_or_data, (list, tuple)):
        parts = [_data(p, pose_topic, cmd_topic) for p in path_or_data]
        return parts[0] if len(parts) == 1 else dynamics_data.concatenate(parts)
    if isinstance(path_or_data, dynamics_data.DynamicsData):
        return path_or_data
    if Path(path_or_data).suffix.lower() == ".csv":
        return dynamics_data.read_csv(path_or_data)
    return bags.read_bag(path_or_data, pose_topic, cmd_topic)


def apply_for(variables):
    if model_kind(variables) == "transformer":
        return dynamics_fit.TRANSFORMER_APPLY

    return mlp_dynamics.MLP_APPLY


def rmse_of(variables, windows) -> float:
    return dynamics_fit.rmse_mm(dynamics_fit.evaluate(apply_for(variables), variables, windows))


def nominal_rmse(windows) -> float:
    return dynamics_fit.rmse_mm(dynamics_fit.evaluate(dynamics_fit.nominal_apply, None, windows))


def fit_transformer(data, out_dir, max_epochs: int = 200, seed: int = 0, cfg=None, desc="fit", max_minutes=None):
    """From scratch on `data` (a CSV path or DynamicsData): returns (FitResult, test windows)."""
    train, val, test = splits(_data(data))
    cfg = cfg or dynamics_fit.FitConfig(
        max_epochs=max_epochs, max_seconds=None if max_minutes is None else 60.0 * max_minutes
    )
    key_init, key_fit = jax.random.split(jax.random.key(seed))
    variables = dynamics_fit.init_transformer(key_init, dynamics_fit.input_stats(train))
    result = dynamics_fit.fit(
        dynamics_fit.TRANSFORMER_APPLY, variables, train, val, key_fit, cfg, checkpoint_dir=out_dir, desc=desc
    )
    return result, test


def fine_tune_transformer(init, data, out_dir, max_epochs_per_stage: int = 200, seed: int = 0, max_minutes=None):
    train, val, test = splits(_data(data))
    variables = load_variables(init) if not isinstance(init, dict) else init
    cfg = dynamics_fit.FitConfig(
        max_epochs=max_epochs_per_stage, max_seconds=None if max_minutes is None else 60.0 * max_minutes
    )
    result, stages = dynamics_fit.fine_tune(
        dynamics_fit.TRANSFORMER_APPLY, variables, train, val, jax.random.key(seed), cfg, checkpoint_dir=out_dir
    )
    return result, stages, test


def distill_mlp(teacher, data, out, max_epochs: int = 200, seed: int = 0):
    train, val, test = splits(_data(data))
    teacher_vars = load_variables(teacher) if not isinstance(teacher, dict) else teacher
    result = distill.distill(
        teacher_vars, train, val, jax.random.key(seed), dynamics_fit.FitConfig(max_epochs=max_epochs, batch_size=256)
    )
    if out is not None:
        save_variables(out, result.variables)
    return result, test


def import_torch(state_dict_path, out):
    import torch

    state = torch.load(state_dict_path, map_location="cpu", weights_only=True)
    variables = convert_state_dict(state)
    save_variables(out, variables)
    return variables


def record(section: str, payload: dict, path: Path) -> None:
    """Merge one command's results into the results JSON (so each number keeps its command)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    results = json.loads(path.read_text()) if path.exists() else {}
    results[section] = payload
    path.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")


# Recipes -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Outputs:
    """Where a recipe writes: the two models, the results JSON and its working files (data, checkpoints)."""

    transformer: Path
    mlp: Path
    results: Path
    workdir: Path

    @classmethod
    def fresh(cls, out: Path, workdir=None) -> "Outputs":
        out = Path(out)
        return cls(
            out / BUNDLED_TRANSFORMER.name,
            out / BUNDLED_MLP.name,
            out / RESULTS_FILE,
            Path(workdir) if workdir else out / "work",
        )

    @classmethod
    def committed(cls, workdir) -> "Outputs":
        return cls(BUNDLED_TRANSFORMER, BUNDLED_MLP, RESULTS, Path(workdir))


def default_out() -> Path:
    return Path("runs") / f"dynamics-{time.strftime('%Y%m%d-%H%M%S')}"


def bundle(rows: int, max_epochs: int, seed: int, outputs: Outputs, skip_mlp: bool = False, max_minutes=None) -> dict:
    workdir = outputs.workdir
    t0 = time.time()
    data = generate_data(rows, seed, "default", workdir / "default.csv")
    result, test = fit_transformer(
        data, workdir / "transformer_best", max_epochs, seed, desc="bundle", max_minutes=max_minutes
    )
    fit_s = time.time() - t0
    outputs.transformer.parent.mkdir(parents=True, exist_ok=True)
    save_variables(outputs.transformer, result.variables, float16=True)
    shipped = load_variables(outputs.transformer)
    out = {
        "rows": rows,
        "seed": seed,
        "max_epochs": max_epochs,
        "max_minutes": max_minutes,
        "epochs_run": result.epochs,
        "wall_s_generate_and_fit": round(fit_s, 1),
        "test_windows": len(test),
        "nominal_rmse_mm": nominal_rmse(test),
        "transformer_float32_rmse_mm": rmse_of(result.variables, test),
        "transformer_bundled_float16_rmse_mm": rmse_of(shipped, test),
        "history_rmse_mm": [
            [round(float(np.sqrt(2 * a) * 1e3), 3), round(float(np.sqrt(2 * b) * 1e3), 3)] for a, b in result.history
        ],
        "asset_bytes": outputs.transformer.stat().st_size,
        "transformer": str(outputs.transformer),
    }
    record("bundle", out, outputs.results)
    if not skip_mlp:
        out["mlp"] = distill_recipe(data, seed, outputs=outputs, teacher=outputs.transformer)
    return out


def distill_recipe(
    data, seed: int, max_epochs: int = 200, outputs: Outputs = None, teacher=BUNDLED_TRANSFORMER
) -> dict:
    t0 = time.time()
    teacher = load_variables(teacher)
    result, test = distill_mlp(teacher, data, None, max_epochs, seed)
    outputs.mlp.parent.mkdir(parents=True, exist_ok=True)
    save_variables(outputs.mlp, result.variables, float16=True)
    shipped = load_variables(outputs.mlp)
    out = {
        "epochs_run": result.epochs,
        "wall_s": round(time.time() - t0, 1),
        "mlp_bundled_float16_rmse_mm": rmse_of(shipped, test),
        "transformer_bundled_float16_rmse_mm": rmse_of(teacher, test),
        "nominal_rmse_mm": nominal_rmse(test),
        "asset_bytes": outputs.mlp.stat().st_size,
        "mlp": str(outputs.mlp),
    }
    record("distill", out, outputs.results)
    return out


def shift_study(
    base, small_rows: int, test_rows: int, max_epochs_per_stage: int, scratch_epochs: int, seed: int, outputs: Outputs
) -> dict:
    """(a) the base model, (b) it fine-tuned, (c) a model from scratch on the same small shifted set,
    all on a separate held-out shifted set."""
    workdir = outputs.workdir
    small = generate_data(small_rows, seed + 1, "shifted", workdir / "shifted_small.csv")
    held_out = dynamics_data.make_windows(generate_data(test_rows, seed + 2, "shifted", workdir / "shifted_test.csv"))
    base_vars = load_variables(base)
    out = {
        "small_rows": small_rows,
        "test_rows": test_rows,
        "base": str(base),
        "nominal_rmse_mm": nominal_rmse(held_out),
        "a_no_fine_tune_rmse_mm": rmse_of(base_vars, held_out),
    }
    t0 = time.time()
    tuned, stages, _ = fine_tune_transformer(
        base_vars, small, workdir / "shifted_fine_tuned", max_epochs_per_stage, seed
    )
    out["b_fine_tuned_rmse_mm"] = rmse_of(tuned.variables, held_out)
    out["b_stages"] = [
        {"trainable": list(g), "best_val_rmse_mm": float(np.sqrt(2 * loss) * 1e3), "epochs": e} for g, loss, e in stages
    ]
    out["b_wall_s"] = round(time.time() - t0, 1)
    t0 = time.time()
    scratch, _ = fit_transformer(small, workdir / "shifted_scratch", scratch_epochs, seed, desc="scratch")
    out["c_scratch_rmse_mm"] = rmse_of(scratch.variables, held_out)
    out["c_epochs_run"] = scratch.epochs
    out["c_wall_s"] = round(time.time() - t0, 1)
    record("shift_study", out, outputs.results)
    return out


# Command line ------------------------------------------------------------------------------------

# recipe -> (results.json sections it records, model files it writes)
RECIPE_WRITES = {
    "bundle": (("bundle", "distill"), ("transformer", "mlp")),
    "distill-bundled": (("distill",), ("mlp",)),
    "shift-study": (("shift_study",), ()),
}


def _shown(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def recipe_outputs(args) -> Outputs:
    """The recipe's Outputs; in a folder of the user's, what it would replace there must not exist yet
    (FileExistsError says what and how to choose another)."""
    if args.replace_committed:
        if args.out is not None:
            raise FileExistsError("give either --out (a new folder) or --replace-committed, not both")
        return Outputs.committed(args.workdir or Path("runs") / "dynamics")
    outputs = Outputs.fresh(args.out or default_out(), args.workdir)
    sections, models = RECIPE_WRITES[args.command]
    if args.command == "bundle" and args.skip_mlp:
        sections, models = ("bundle",), ("transformer",)
    existing = [str(getattr(outputs, m)) for m in models if getattr(outputs, m).exists()]
    if outputs.results.exists():
        recorded = json.loads(outputs.results.read_text())
        existing += [f"{outputs.results} [{s}]" for s in sections if s in recorded]
    if existing:
        raise FileExistsError(
            f"{', '.join(existing)} already exist(s): give --out a new folder "
            f"(or --replace-committed for the bundled models)"
        )
    return outputs


DATA_HELP = (
    "the recording: a CSV, a ROS 2 bag folder (sqlite3 or mcap) or a ROS 1 .bag; several are pooled in their "
    "order, the last one's end held out"
)


def _data_flags(p):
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


SEED_HELP = "seed of the split and the initialisation (default: 0)"
ROBOT_HELP = (
    "the simulated robot: default, shifted (another floor and motor, for fine-tuning studies), or a JSON file "
    "of its floor patches and motor constants (docs/robot.md) (default: default)"
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vtsrl dynamics", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)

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

    p = sub.add_parser("fit", help="train a Transformer from scratch")
    _data_flags(p)
    p.add_argument("--out", required=True, help="orbax checkpoint directory (best validation epoch)")
    p.add_argument(
        "--max-epochs", type=int, default=200, help="epochs at most; early stopping on validation (default: 200)"
    )
    p.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall-clock budget: no epoch starts that would end after it (default: none)",
    )
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)

    p = sub.add_parser("fine-tune", help="progressive unfreezing on new data")
    p.add_argument("--init", required=True, help="checkpoint to start from (orbax dir or .msgpack)")
    _data_flags(p)
    p.add_argument("--out", required=True, help="the fine-tuned model: an orbax directory, or a .msgpack file")
    p.add_argument(
        "--max-epochs-per-stage",
        type=int,
        default=200,
        help="epochs at most per unfreezing stage; early stopping on validation (default: 200)",
    )
    p.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall-clock budget of the whole fine-tune: no epoch starts that would end after it (default: none)",
    )
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)

    p = sub.add_parser("distill", help="train the MLP surrogate on a Transformer's outputs")
    p.add_argument("--teacher", required=True, help="the Transformer whose outputs the MLP learns")
    _data_flags(p)
    p.add_argument("--out", required=True, help="the MLP: an orbax directory, or a .msgpack file")
    p.add_argument(
        "--max-epochs", type=int, default=200, help="epochs at most; early stopping on validation (default: 200)"
    )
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

    def outputs_flags(p):
        p.add_argument(
            "--out",
            type=Path,
            default=None,
            help="new folder for the models and results.json (default: runs/dynamics-<time>/)",
        )
        p.add_argument(
            "--replace-committed",
            action="store_true",
            help=f"write the bundled models every default run uses ({_shown(BUNDLED_TRANSFORMER.parent)}/) "
            f"and the committed {_shown(RESULTS)} instead of a new folder",
        )
        p.add_argument("--workdir", type=Path, default=None, help="data and checkpoints (default: OUT/work)")

    p = sub.add_parser("bundle", help="build the shipped models (see experiments/dynamics/README.md)")
    p.add_argument("--rows", type=int, default=50_000, help="simulated commands to fit on (default: 50000)")
    p.add_argument("--max-epochs", type=int, default=15, help="epochs at most of the Transformer's fit (default: 15)")
    p.add_argument(
        "--max-minutes", type=float, default=20.0, help="wall-clock budget of the fit: no epoch starts after it"
    )
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)
    p.add_argument("--skip-mlp", action="store_true", help="fit the Transformer only, not the distilled MLP")
    outputs_flags(p)

    p = sub.add_parser("distill-bundled", help="distill the shipped MLP from the shipped Transformer")
    p.add_argument("--rows", type=int, default=50_000, help="simulated commands to distill on (default: 50000)")
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)
    p.add_argument(
        "--max-epochs", type=int, default=200, help="epochs at most; early stopping on validation (default: 200)"
    )
    p.add_argument("--teacher", default=str(BUNDLED_TRANSFORMER), help="the Transformer to distill (default: bundled)")
    outputs_flags(p)

    p = sub.add_parser("shift-study", help="fine-tuning comparison on the shifted robot")
    p.add_argument(
        "--base", default=str(BUNDLED_TRANSFORMER), help="the model fine-tuned (default: the bundled Transformer)"
    )
    p.add_argument(
        "--small-rows", type=int, default=4_000, help="rows of the shifted robot's small recording (default: 4000)"
    )
    p.add_argument("--test-rows", type=int, default=10_000, help="held-out rows of the shifted robot (default: 10000)")
    p.add_argument(
        "--max-epochs-per-stage", type=int, default=20, help="epochs at most per unfreezing stage (default: 20)"
    )
    p.add_argument(
        "--scratch-epochs",
        type=int,
        default=100,
        help="epochs at most of the from-scratch fit beside it (default: 100)",
    )
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)
    outputs_flags(p)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in WRITES_NEW_OUT and Path(args.out).exists():
        print(f"error: --out {args.out} already exists: name a new one (nothing was written)", file=sys.stderr)
        return 2
    if hasattr(args, "pose_topic"):  # a recording given: read once, on the topics named
        try:
            args.data = _data(args.data, args.pose_topic, args.cmd_topic)
        except (dynamics_data.DataError, OSError) as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
    if args.command in RECIPE_WRITES:
        try:
            outputs = recipe_outputs(args)
        except FileExistsError as error:
            parser.error(str(error))
        print(
            f"writing to {outputs.results.parent}" + (" (the committed files)" if args.replace_committed else ""),
            file=sys.stderr,
        )
    if args.command == "drive":
        return drive_command(args)
    if args.command == "generate":
        try:
            robot = robot_sim.load_robot(args.robot)
        except robot_sim.RobotError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        data = generate_data(args.rows, args.seed, robot, args.out, args.format)
        print(f"wrote {len(data)} rows to {args.out}")
    elif args.command == "fit":
        result, test = fit_transformer(args.data, args.out, args.max_epochs, args.seed, max_minutes=args.max_minutes)
        print(
            json.dumps(
                {
                    "epochs": result.epochs,
                    "test_rmse_mm": rmse_of(result.variables, test),
                    "nominal_rmse_mm": nominal_rmse(test),
                    "checkpoint": args.out,
                }
            )
        )
    elif args.command == "fine-tune":
        result, stages, test = fine_tune_transformer(
            args.init, args.data, args.out, args.max_epochs_per_stage, args.seed, args.max_minutes
        )
        before = load_variables(args.init) if not isinstance(args.init, dict) else args.init
        print(
            json.dumps(
                {
                    "epochs": result.epochs,
                    "test_rmse_mm_before": rmse_of(before, test),
                    "test_rmse_mm": rmse_of(result.variables, test),
                    "nominal_rmse_mm": nominal_rmse(test),
                    "checkpoint": args.out,
                }
            )
        )
    elif args.command == "distill":
        result, test = distill_mlp(args.teacher, args.data, args.out, args.max_epochs, args.seed)
        print(json.dumps({"epochs": result.epochs, "test_rmse_mm": rmse_of(result.variables, test)}))
    elif args.command == "import-torch":
        import_torch(args.state_dict, args.out)
        print(f"wrote {args.out}")
    elif args.command == "evaluate":
        spec = {"transformer": BUNDLED_TRANSFORMER, "mlp": BUNDLED_MLP}.get(args.model, args.model)
        data = _data(args.data)
        windows = splits(data)[2] if args.split == "test" else dynamics_data.make_windows(data)
        print(
            json.dumps(
                {
                    "model_rmse_mm": rmse_of(load_variables(spec), windows),
                    "nominal_rmse_mm": nominal_rmse(windows),
                    "windows": len(windows),
                }
            )
        )
    elif args.command == "bundle":
        print(
            json.dumps(
                bundle(args.rows, args.max_epochs, args.seed, outputs, args.skip_mlp, args.max_minutes), indent=2
            )
        )
    elif args.command == "distill-bundled":
        data = generate_data(args.rows, args.seed, "default")
        print(json.dumps(distill_recipe(data, args.seed, args.max_epochs, outputs, args.teacher), indent=2))
    elif args.command == "shift-study":
        print(
            json.dumps(
                shift_study(
                    args.base,
                    args.small_rows,
                    args.test_rows,
                    args.max_epochs_per_stage,
                    args.scratch_epochs,
                    args.seed,
                    outputs,
                ),
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
