"""Checkpoints of the complete training carry with orbax, plus a small JSON manifest.

orbax writes each step to a temporary directory and renames it when complete, so an interrupted
save never leaves a half checkpoint behind; the manifest (config, static hash, project version) is
written with an atomic rename too. Restoring a checkpoint of another config or version fails with
a message that says which. A carry split over several devices (Config.devices) is saved and
restored with its sharding; the manifest records the device count, and a resume on another count
is refused (each device's replay ring is its own, so the rows would not mean the same).
"""

import json
import os
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from vtsrl import __version__
from vtsrl.config import Config

MANIFEST = "manifest.json"


class CheckpointMismatch(ValueError):
    pass


def write_json_atomic(path: Path, payload) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=2, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _manager(directory: Path) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=2, create=True, enable_async_checkpointing=False)
    return ocp.CheckpointManager(Path(directory).absolute(), options=options)


def save(directory: Path, step: int, state, config: Config, devices: int = 1) -> None:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    manager = _manager(directory)
    if step not in manager.all_steps():  # a step is saved once; its carry is the same every time
        manager.save(step, args=ocp.args.StandardSave(state), force=True)
        manager.wait_until_finished()
    manager.close()
    if jax.process_index() == 0:  # on several hosts every process saves its shards, one the manifest
        write_json_atomic(
            directory / MANIFEST,
            {
                "version": __version__,
                "static_hash": config.static_hash(),
                "config": config.to_dict(),
                "step": step,
                "devices": devices,
            },
        )


def latest_step(directory: Path):
    directory = Path(directory)
    if not (directory / MANIFEST).exists():
        return None
    manager = _manager(directory)
    step = manager.latest_step()
    manager.close()
    return step


def check_compatible(directory: Path, config: Config, devices: int | None = None) -> dict:
    """The manifest, after checking version, static config and (if given) the device count."""
    manifest_path = Path(directory) / MANIFEST
    if not manifest_path.exists():
        raise CheckpointMismatch(f"no checkpoint manifest at {manifest_path}")
    manifest = json.loads(manifest_path.read_text())
    if manifest.get("version") != __version__:
        raise CheckpointMismatch(
            f"checkpoint in {directory} was written by vtsrl {manifest.get('version')}, this is {__version__}"
        )
    if manifest.get("static_hash") != config.static_hash():
        theirs = manifest.get("config", {})
        differing = sorted(
            k
            for k, v in config.to_dict().items()
            if theirs.get(k) != v
            and k not in ("total_steps", "eval_every_chunks", "checkpoint_every_chunks", "devices")
        )
        raise CheckpointMismatch(f"checkpoint in {directory} is of another config; fields that differ: {differing}")
    written_on = manifest.get("devices", 1)  # manifests from before Config.devices: one device
    if devices is not None and written_on != devices:
        raise CheckpointMismatch(
            f"checkpoint in {directory} holds a carry split over {written_on} device(s), this run has {devices}; "
            f"resume with devices = {written_on}"
        )
    return manifest


def restore(directory: Path, like, config: Config, step=None, devices: int | None = None):
    """Restore into the structure, dtypes and shardings of `like`, after checking config and version."""
    check_compatible(directory, config, devices)
    manager = _manager(directory)
    step = manager.latest_step() if step is None else step
    abstract = jax.tree.map(
        lambda x: (
            jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype)
            if not hasattr(x, "sharding")
            else ocp.utils.to_shape_dtype_struct(x)
        ),
        like,
    )
    state = manager.restore(step, args=ocp.args.StandardRestore(abstract))
    manager.close()
    return state, step
