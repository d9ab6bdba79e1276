"""What a user does with recordings, as functions: simulate one, read one (a CSV, a ROS bag, several
pooled), fit a Transformer on it, fine-tune one, distill the MLP, import the authors' torch
weights, score a model. The command line (`vtsrl dynamics ...`) and the studies in
experiments/dynamics call these; nothing here parses arguments or prints."""

from pathlib import Path

import jax

from envs.dynamics_pipeline import bags, distill, dynamics_data, dynamics_fit, recording, robot_sim
from envs.dynamics_pipeline.model_files import save_variables
from envs.dynamics_pipeline.torch_import import convert_state_dict
from envs.limo import mlp_dynamics
from envs.limo.dynamics_models import load_variables, model_kind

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


def splits(data):
    return dynamics_data.split(dynamics_data.make_windows(data))


def read_data(path_or_data, pose_topic: str = bags.DEFAULT_POSE_TOPIC, cmd_topic: str = bags.DEFAULT_CMD_TOPIC):
    """Rows from a DynamicsData, a CSV (either layout), or a ROS bag (a ROS 2 bag folder or a ROS 1
    .bag, its pose and commands on these topics: envs.dynamics_pipeline.bags); a list of them pooled
    in its order (the last one's end is the held-out split)."""
    if isinstance(path_or_data, (list, tuple)):
        parts = [read_data(p, pose_topic, cmd_topic) for p in path_or_data]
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
    train, val, test = splits(read_data(data))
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
    train, val, test = splits(read_data(data))
    variables = load_variables(init) if not isinstance(init, dict) else init
    cfg = dynamics_fit.FitConfig(
        max_epochs=max_epochs_per_stage, max_seconds=None if max_minutes is None else 60.0 * max_minutes
    )
    result, stages = dynamics_fit.fine_tune(
        dynamics_fit.TRANSFORMER_APPLY, variables, train, val, jax.random.key(seed), cfg, checkpoint_dir=out_dir
    )
    return result, stages, test


def distill_mlp(teacher, data, out, max_epochs: int = 200, seed: int = 0):
    train, val, test = splits(read_data(data))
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
