"""What a run folder holds, read in one place: the files a run writes (a folder with any of them is
never started over), and its config.json, checked before anything trusts it."""

import json
from pathlib import Path

from vtsrl.policy import BEST_POLICY_FILE, POLICY_FILE

CONFIG_FILE = "config.json"
# Files a run writes; a folder with any of them holds a run that a fresh start would overwrite.
RUN_FILES = (CONFIG_FILE, "metrics.jsonl", POLICY_FILE, BEST_POLICY_FILE, "eval.json", "checkpoints")


class RunExists(FileExistsError):
    """A run folder that already holds a run, given without resume: its files are never replaced."""


class RunFolderError(ValueError):
    """A run folder whose own record (config.json) is missing or damaged."""


def refuse_to_overwrite(run_dir: Path) -> None:
    run_dir = Path(run_dir)
    found = [name for name in RUN_FILES if (run_dir / name).exists()]
    if found:
        raise RunExists(
            f"{run_dir} already holds a run ({', '.join(found)}); continue it with --resume "
            f"(--run-dir {run_dir} --resume), or start over in another --run-dir "
            f"(or remove this one first: rm -r {run_dir})"
        )


def read_run_config(run_dir: Path) -> dict:
    """The config dict a run was started with, from its config.json; RunFolderError naming the file
    when it is missing, not JSON, or has no config object."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise RunFolderError(f"{path} not found: {run_dir} is not a run folder that `train` wrote")
    try:
        config = json.loads(path.read_text())["config"]
    except (ValueError, KeyError, TypeError) as error:
        raise RunFolderError(
            f"{path} is damaged ({type(error).__name__}: {error}); it is the run's record of its config"
        ) from error
    if not isinstance(config, dict):
        raise RunFolderError(f"{path} has no config object under 'config'")
    return config
