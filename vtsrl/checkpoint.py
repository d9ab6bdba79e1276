"""Checkpoints of the complete training carry with orbax, plus a small JSON manifest.

orbax writes each step to a temporary directory and renames it when complete, so an interrupted
save never leaves a half checkpoint behind; the manifest (config, static hash, project version) is
written with an atomic rename too. Restoring a checkpoint of another config or version fails with
a message that says which. A carry split over several devices (Config.devices) is saved and
restored with its sharding; the manifest records the device count, and a resume on another count
is refused (each device's replay ring is its own, so the rows would not mean the same).

The manifest also holds a sha256 of every kept step's files. A restore checks it first, so a step
truncated or overwritten after it was written (a full disk, a bad copy) is never read as a carry:
the restore says so and falls back to the step before.
"""

import hashlib
import json
import sys
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from vtsrl import __version__
from vtsrl.config import Config
from vtsrl.files import write_json_atomic  # noqa: F401 (callers write their JSON through it)

MANIFEST = "manifest.json"


class CheckpointMismatch(ValueError):
    pass


class CheckpointDamaged(RuntimeError):
    """No kept step of a checkpoint folder is intact."""


def step_digest(directory: Path, step: int) -> str:
    """sha256 over the relative paths and bytes of every file of one saved step."""
    root = Path(directory) / str(step)
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(root)).encode())
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def _manager(directory: Path) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=2, create=True, enable_async_checkpointing=False)
    return ocp.CheckpointManager(Path(directory).absolute(), options=options)


def save(directory: Path, step: int, state, config: Config, devices: int = 1) -> None:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    manager = _manager(directory)
    recorded = _read_manifest(directory).get("digests", {})
    if step in manager.all_steps() and recorded and _damage(directory, step, recorded) is not None:
        manager.delete(step)  # a damaged copy of this step (a resume fell back past it): write it anew
    if step not in manager.all_steps():  # a step is saved once; its carry is the same every time
        manager.save(step, args=ocp.args.StandardSave(state), force=True)
        manager.wait_until_finished()
    kept = manager.all_steps()
    manager.close()
    if jax.process_index() == 0:  # on several hosts every process saves its shards, one the manifest
        earlier = _read_manifest(directory).get("digests", {})
        digests = {str(s): earlier[str(s)] for s in kept if str(s) in earlier and s != step}
        digests[str(step)] = step_digest(directory, step)
        write_json_atomic(
            directory / MANIFEST,
            {
                "version": __version__,
                "static_hash": config.static_hash(),
                "config": config.to_dict(),
                "step": step,
                "devices": devices,
                "digests": digests,
            },
        )


def _read_manifest(directory: Path) -> dict:
    path = Path(directory) / MANIFEST
    try:
        return json.loads(path.read_text()) if path.exists() else {}
    except (OSError, ValueError):
        return {}


def latest_step(directory: Path):
    directory = Path(directory)
    if not (directory / MANIFEST).exists():
        return None
    manager = _manager(directory)
    step = manager.latest_step()
    manager.close()
    return step


def latest_intact_step(directory: Path):
    """The newest kept step whose files match their recorded digest (None if there is none): the
    step a resume continues from. Damaged steps are named on stderr."""
    directory = Path(directory)
    if not (directory / MANIFEST).exists():
        return None
    digests = _read_manifest(directory).get("digests", {})
    manager = _manager(directory)
    steps = sorted(manager.all_steps(), reverse=True)
    manager.close()
    for step in steps:
        why = _damage(directory, step, digests)
        if why is None:
            return step
        print(f"checkpoint step {step} in {directory} is damaged ({why}); trying an earlier one", file=sys.stderr)
    return None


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


def _damage(directory: Path, step: int, digests: dict):
    """Why a step cannot be trusted, or None. A manifest without digests (older runs) trusts all."""
    if not digests:
        return None
    if str(step) not in digests:
        return "no digest recorded (stopped before its manifest was written)"
    if step_digest(directory, step) != digests[str(step)]:
        return "its files differ from the digest written with it (truncated or overwritten)"
    return None


def restore(directory: Path, like, config: Config, step=None, devices: int | None = None):
    """Restore into the structure, dtypes and shardings of `like`, after checking config and version.
    Without `step`: the latest intact step, falling back (with a message) past damaged ones."""
    manifest = check_compatible(directory, config, devices)
    digests = manifest.get("digests", {})
    manager = _manager(directory)
    candidates = sorted(manager.all_steps(), reverse=True) if step is None else [step]
    abstract = jax.tree.map(
        lambda x: (
            jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype)
            if not hasattr(x, "sharding")
            else ocp.utils.to_shape_dtype_struct(x)
        ),
        like,
    )
    problems = []
    try:
        for candidate in candidates:
            why = _damage(directory, candidate, digests)
            if why is None:
                try:
                    return manager.restore(candidate, args=ocp.args.StandardRestore(abstract)), candidate
                except Exception as error:  # orbax's own errors vary by what is missing
                    why = f"{type(error).__name__}: {error}"
            problems.append(f"step {candidate}: {why}")
            print(
                f"checkpoint step {candidate} in {directory} is damaged ({why}); trying an earlier one", file=sys.stderr
            )
    finally:
        manager.close()
    raise CheckpointDamaged(f"no intact checkpoint in {directory}: " + "; ".join(problems or ["none saved"]))
