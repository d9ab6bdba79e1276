"""The recipes behind the bundled dynamics models and the fine-tuning study, each writing its models,
data and results.json into a new folder (default runs/dynamics-<time>/); only
`--replace-committed` writes the bundled models every default run loads (envs/limo/assets/) and
the committed experiments/dynamics/results.json:

    python -m experiments.dynamics.studies bundle [--rows 50000 --max-epochs 15 --max-minutes 20]
    python -m experiments.dynamics.studies distill-bundled
    python -m experiments.dynamics.studies shift-study

bundle: simulated recordings of the default robot, the Transformer fitted on them and saved in
float16, the MLP distilled from it. distill-bundled: that last step alone, from the bundled
Transformer. shift-study: on the shifted robot, (a) the bundled model as it is, (b) fine-tuned on a
small recording, (c) fitted from scratch on the same recording, each scored on held-out rows.
"""

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from envs.dynamics_pipeline import dynamics_data
from envs.dynamics_pipeline.model_files import save_variables
from envs.dynamics_pipeline.recipes import (
    distill_mlp,
    fine_tune_transformer,
    fit_transformer,
    generate_data,
    nominal_rmse,
    rmse_of,
)
from envs.limo.dynamics_models import BUNDLED_MLP, BUNDLED_TRANSFORMER, load_variables

ROOT = Path(__file__).resolve().parents[2]
RESULTS = Path(__file__).resolve().parent / "results.json"
RESULTS_FILE = "results.json"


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


SEED_HELP = "seed of the data, the split and the initialisation (default: 0)"


def _outputs_flags(p) -> None:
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.dynamics.studies",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("bundle", help="build the shipped models (see experiments/dynamics/README.md)")
    p.add_argument("--rows", type=int, default=50_000, help="simulated commands to fit on (default: 50000)")
    p.add_argument("--max-epochs", type=int, default=15, help="epochs at most of the Transformer's fit (default: 15)")
    p.add_argument(
        "--max-minutes", type=float, default=20.0, help="wall-clock budget of the fit: no epoch starts after it"
    )
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)
    p.add_argument("--skip-mlp", action="store_true", help="fit the Transformer only, not the distilled MLP")
    _outputs_flags(p)

    p = sub.add_parser("distill-bundled", help="distill the shipped MLP from the shipped Transformer")
    p.add_argument("--rows", type=int, default=50_000, help="simulated commands to distill on (default: 50000)")
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)
    p.add_argument(
        "--max-epochs", type=int, default=200, help="epochs at most; early stopping on validation (default: 200)"
    )
    p.add_argument("--teacher", default=str(BUNDLED_TRANSFORMER), help="the Transformer to distill (default: bundled)")
    _outputs_flags(p)

    p = sub.add_parser("shift-study", help="fine-tuning comparison on the shifted robot")
    p.add_argument("--base", default=str(BUNDLED_TRANSFORMER), help="the model fine-tuned (default: the bundled one)")
    p.add_argument("--small-rows", type=int, default=4_000, help="rows of the shifted robot's small recording")
    p.add_argument("--test-rows", type=int, default=10_000, help="held-out rows of the shifted robot (default: 10000)")
    p.add_argument("--max-epochs-per-stage", type=int, default=20, help="epochs at most per unfreezing stage")
    p.add_argument("--scratch-epochs", type=int, default=100, help="epochs at most of the from-scratch fit beside it")
    p.add_argument("--seed", type=int, default=0, help=SEED_HELP)
    _outputs_flags(p)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        outputs = recipe_outputs(args)
    except FileExistsError as error:
        parser.error(str(error))
    where = " (the committed files)" if args.replace_committed else ""
    print(f"writing to {outputs.results.parent}{where}", file=sys.stderr)
    if args.command == "bundle":
        result = bundle(args.rows, args.max_epochs, args.seed, outputs, args.skip_mlp, args.max_minutes)
    elif args.command == "distill-bundled":
        data = generate_data(args.rows, args.seed, "default")
        result = distill_recipe(data, args.seed, args.max_epochs, outputs, args.teacher)
    else:
        result = shift_study(args.base, args.small_rows, args.test_rows, args.max_epochs_per_stage,
                             args.scratch_epochs, args.seed, outputs)  # fmt: skip
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
