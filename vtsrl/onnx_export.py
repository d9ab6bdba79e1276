"""A run's trained policy as `policy.onnx` (`policy_best.onnx` for the best evaluated one), verified;
`python -m train export` is its command line.

The conversion reads only `policy.npz` or `policy_best.npz` (the actor's arrays and metadata, written by the trainer)
and needs NumPy, torch and onnx: it rebuilds the actor as a torch module with the action decoding
to robot units inside the graph, loads the weights (flax Dense kernels are (in, out), torch Linear
weights (out, in): transposed), and exports with the dynamo exporter at opset 18 as one file.

Every export is verified before it is renamed into place: the full onnx checker, then onnxruntime
against the JAX policy on observations from env rollouts (JAX is imported only for this), max abs
difference <= 1e-5. A failure leaves no file behind. `--verify-only` checks an existing export.
"""

import functools
import json
import logging
import math
import statistics
import time
import warnings
from pathlib import Path

import numpy as np

from vtsrl import __version__
from vtsrl.files import atomic_write
from vtsrl.onnx_policy import OBS_LAYOUT, robot_session  # noqa: F401 (OBS_LAYOUT: for callers)
from vtsrl.policy import BEST_POLICY_FILE, POLICY_FILE, PolicyFileError, dense_name, layer_sizes, read_policy, unflatten

ONNX_FILE = "policy.onnx"
# --policy NAME -> (the trainer's file in the run folder, the export's default name beside it)
POLICIES = {"final": (POLICY_FILE, ONNX_FILE), "best": (BEST_POLICY_FILE, "policy_best.onnx")}
OPSET = 18
TOLERANCE = 1e-5
INSTALL_HINT = "pip install -e '.[export]'"


class ExportError(RuntimeError):
    """Bad input or missing tools: the message says what to do."""


class VerificationError(ExportError):
    """The exported graph does not compute the JAX policy."""


def action_units(meta: dict) -> list:
    steer = {"name": "steering", "unit": "rad", "range": [-1.0, 1.0]}
    speed = {"name": "linear_velocity", "unit": "m/s", "range": [-1.0, 1.0]}
    if meta["fixed_duration"] is not None:
        return [speed, steer]
    return [{"name": "duration", "unit": "s", "range": [meta["d_min"], meta["d_max"]]}, speed, steer]


def metadata_props(meta: dict) -> dict:
    return {
        "observation_layout": json.dumps(OBS_LAYOUT),
        "action_units": json.dumps(action_units(meta)),
        "algorithm": meta["algo"],
        "training_config_hash": meta["static_hash"],
        "vtsrl_version": meta["version"],
        "obs_size": str(meta["obs_size"]),
        "action_size": str(meta["action_size"]),
        "d_min_s": repr(float(meta["d_min"])),
        "d_max_s": repr(float(meta["d_max"])),
        # fixed-rate SAC outputs no duration: the robot holds each command this long
        "fixed_duration_s": "none" if meta["fixed_duration"] is None else repr(float(meta["fixed_duration"])),
        # the arena the policy was trained on, by name and content hash (a policy from before maps
        # were files was trained on the paper's and has no hash)
        "map": meta.get("map", "paper"),
        "map_sha256": meta.get("map_hash", ""),
        # trained over many arenas (then map_sha256 names the list): the policy is meant for others
        "maps": json.dumps(meta.get("maps", [])),
    }


def _need(module: str):
    try:
        return __import__(module)
    except ImportError as error:
        raise ExportError(
            f"{module} is not installed ({error}); the export needs the 'export' extra: {INSTALL_HINT}"
        ) from error


# run folder -------------------------------------------------------------------------------------


def load_run(run_dir, policy_file: str = POLICY_FILE) -> tuple[dict, dict]:
    """-> (flat actor arrays, metadata) of a run folder's policy_file (policy.npz, or the trainer's
    policy_best.npz), after checking it is complete and ours."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ExportError(f"run folder {run_dir} does not exist (pass --run runs/<algo>-<time>)")
    path = run_dir / policy_file
    if not path.exists():
        raise ExportError(
            f"run folder {run_dir} is incomplete: no {policy_file}. The trainer writes it when a run "
            f"ends or is interrupted; if training is still going, wait for it, and if it was killed, "
            f"finish it with `python -m train train --resume --run-dir {run_dir}`"
        )
    try:
        flat, meta = read_policy(path)
    except PolicyFileError as error:
        raise ExportError(f"run folder {run_dir} is incomplete or damaged: {error}") from error
    if meta["version"] != __version__:
        raise ExportError(
            f"{path} was written by vtsrl {meta['version']}, this is vtsrl {__version__}: export it "
            f"with that version, or retrain"
        )
    manifest = run_dir / "checkpoints" / "manifest.json"
    if manifest.exists():
        m = json.loads(manifest.read_text())
        if m.get("version") != __version__:
            raise ExportError(
                f"checkpoint in {manifest.parent} was written by vtsrl {m.get('version')}, this is "
                f"vtsrl {__version__}: export it with that version, or retrain"
            )
        if m.get("static_hash") != meta["static_hash"]:
            raise ExportError(
                f"{path} (config {meta['static_hash']}) and the checkpoint in {manifest.parent} "
                f"(config {m.get('static_hash')}) are of different runs"
            )
    return flat, meta


# torch ------------------------------------------------------------------------------------------


def build_module(meta: dict):
    """The actor as a torch module: obs (B, obs_size) -> action (B, 3 or 2) in robot units."""
    torch = _need("torch")
    nn = torch.nn

    class DeployedPolicy(nn.Module):
        def __init__(self):
            super().__init__()
            sizes = layer_sizes(meta)
            self.layers = nn.ModuleList(nn.Linear(i, o) for i, o in zip(sizes[:-1], sizes[1:]))
            self.action_size = int(meta["action_size"])
            self.fixed = meta["fixed_duration"] is not None
            self.d_min, self.d_max = float(meta["d_min"]), float(meta["d_max"])

        def forward(self, obs):
            x = obs
            for layer in self.layers[:-1]:
                x = torch.relu(layer(x))
            # the first half of the output is the Gaussian's mean; deterministic action = tanh(mean)
            a = torch.tanh(self.layers[-1](x)[:, : self.action_size])
            if self.fixed:
                return a  # (V m/s, steering rad); the duration is in the metadata
            # the same expression as LimoEnv._decode, so float32 rounding matches too
            duration = self.d_min + (a[:, 0:1] + 1.0) * 0.5 * (self.d_max - self.d_min)
            return torch.cat([duration, a[:, 1:]], dim=1)

    return DeployedPolicy().eval()


def load_weights(module, flat: dict) -> None:
    """flax Dense kernel (in, out) -> torch Linear weight (out, in)."""
    torch = _need("torch")
    with torch.no_grad():
        for i, layer in enumerate(module.layers):
            kernel = flat[f"{dense_name(i)}/kernel"].T
            bias = flat[f"{dense_name(i)}/bias"]
            if tuple(layer.weight.shape) != kernel.shape or tuple(layer.bias.shape) != bias.shape:
                raise ExportError(f"layer {i}: torch expects {tuple(layer.weight.shape)}, policy has {kernel.shape}")
            layer.weight.copy_(torch.from_numpy(np.ascontiguousarray(kernel, np.float32)))
            layer.bias.copy_(torch.from_numpy(np.asarray(bias, np.float32)))


def to_onnx(module, meta: dict):
    """-> onnx ModelProto with the metadata, weights embedded (never an external-data sidecar)."""
    torch = _need("torch")
    onnx = _need("onnx")
    _need("onnxscript")  # the dynamo exporter's backend; its ImportError would not say which extra
    example = torch.zeros((4, int(meta["obs_size"])), dtype=torch.float32)  # 4: not specialised like 1
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # it warns about torchvision ops this model never uses
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            program = torch.onnx.export(
                module,
                (example,),
                dynamo=True,
                opset_version=OPSET,
                input_names=["obs"],
                output_names=["action"],
                dynamic_shapes={"obs": {0: torch.export.Dim("batch")}},
                external_data=False,
                verbose=False,
            )
    finally:
        quiet.setLevel(level)
    # the proto in memory: we write the bytes ourselves, so nothing can go to a sidecar file
    model = program.model_proto
    model.producer_name, model.producer_version = "vtsrl", __version__
    model.doc_string = (
        "Deterministic policy of a vtsrl run: obs (batch, 49) float32 -> action in robot units; "
        "see the metadata for the layout and units."
    )
    onnx.helper.set_model_props(model, metadata_props(meta))
    external = [t.name for t in model.graph.initializer if t.data_location == onnx.TensorProto.EXTERNAL]
    if external:
        raise ExportError(f"exporter put {external} in external data; the deployed file must be self-contained")
    return model


# verification -----------------------------------------------------------------------------------


def rollout_observations(flat: dict, meta: dict, count: int = 1024, seed: int = 0, num_envs: int = 16) -> np.ndarray:
    """(>= count, obs_size) observations from kinematic-env rollouts of the policy's own stochastic
    actions, so the check sees the states the robot will meet (not random noise)."""
    import jax

    collect = _rollout_program(
        tuple(meta["hidden_sizes"]),
        int(meta["action_size"]),
        meta["fixed_duration"],
        float(meta["d_min"]),
        float(meta["d_max"]),
        math.ceil(count / num_envs),
        num_envs,
    )
    params = jax.tree.map(jax.numpy.asarray, unflatten(flat))
    return np.asarray(collect(params, jax.random.PRNGKey(seed)), np.float32)


@functools.lru_cache(maxsize=8)
def _rollout_program(hidden_sizes, action_size, fixed_duration, d_min, d_max, steps, num_envs):
    """Compiled once per network shape and env, so repeated verifications do not recompile."""
    import jax

    from envs.limo import LimoEnv
    from vtsrl.networks import Actor, sample_action

    env = LimoEnv(dynamics="kinematic", fixed_duration=fixed_duration, d_min=d_min, d_max=d_max)
    actor = Actor(hidden_sizes, action_size)

    @jax.jit
    def collect(params, key):
        k_reset, k_run = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))

        def one(state, k):
            mean, log_std = actor.apply(params, state.obs)
            action, _ = sample_action(k, mean, log_std)
            return jax.vmap(env.step)(state, action), state.obs

        _, obs = jax.lax.scan(one, state, jax.random.split(k_run, steps))
        return obs.reshape(-1, obs.shape[-1])

    return collect


def verify(onnx_path, flat: dict, meta: dict, num_obs: int = 1024, tolerance: float = TOLERANCE, seed: int = 0) -> dict:
    """Full onnx check, then onnxruntime vs the JAX policy; raises VerificationError on any mismatch."""
    onnx = _need("onnx")
    from vtsrl.policy import reference_action

    onnx_path = str(onnx_path)
    try:
        onnx.checker.check_model(onnx_path, full_check=True)
    except Exception as error:
        raise VerificationError(f"onnx checker rejected {onnx_path}: {error}") from error
    props = {p.key: p.value for p in onnx.load(onnx_path, load_external_data=False).metadata_props}
    expected = metadata_props(meta)
    wrong = sorted(k for k, v in expected.items() if props.get(k) != v)
    if wrong:
        raise VerificationError(f"{onnx_path}: metadata {wrong} do not describe this policy.npz")

    obs = rollout_observations(flat, meta, num_obs, seed)
    want = np.asarray(reference_action(flat, meta)(obs))
    session = robot_session(onnx_path)
    (got,) = session.run(["action"], {"obs": obs})
    if got.shape != want.shape or got.dtype != np.float32:
        raise VerificationError(f"onnx output is {got.dtype}{got.shape}, the JAX policy gives float32{want.shape}")
    diff = np.abs(got.astype(np.float64) - want.astype(np.float64))
    max_diff = float(diff.max())
    if not max_diff <= tolerance:  # `not <=` so NaN fails too
        row, col = np.unravel_index(int(np.nanargmax(diff)), diff.shape) if np.isfinite(diff).any() else (0, 0)
        raise VerificationError(
            f"onnxruntime and the JAX policy differ by {max_diff:.3g} (> {tolerance:g}) on {len(obs)} rollout "
            f"observations; worst: observation {row}, output {col}: onnx {got[row, col]:.7g}, jax {want[row, col]:.7g}"
        )
    # batch 1 must work too: the robot feeds one observation at a time
    (single,) = session.run(["action"], {"obs": obs[:1]})
    if not np.abs(single - want[:1]).max() <= tolerance:
        raise VerificationError("onnx output at batch 1 differs from the JAX policy")
    return {"observations": int(len(obs)), "max_abs_diff": max_diff}


def latency(onnx_path, obs_size: int = 49, calls: int = 1000) -> float:
    """Median seconds of one onnxruntime call at batch 1 (after a warm-up)."""
    session = robot_session(str(onnx_path))
    x = np.zeros((1, obs_size), np.float32)
    for _ in range(20):
        session.run(["action"], {"obs": x})
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        session.run(["action"], {"obs": x})
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


# pipeline ---------------------------------------------------------------------------------------


def export_run(
    run_dir,
    output=None,
    verify_only: bool = False,
    num_obs: int = 1024,
    tolerance: float = TOLERANCE,
    latency_calls: int = 1000,
    seed: int = 0,
    log=print,
    policy_file: str = POLICY_FILE,
) -> dict:
    """Convert, verify, then rename into place; -> report. Raises ExportError (VerificationError)."""
    run_dir = Path(run_dir)
    default_name = next((onnx for npz, onnx in POLICIES.values() if npz == policy_file), ONNX_FILE)
    output = Path(output) if output else run_dir / default_name
    flat, meta = load_run(run_dir, policy_file)
    _need("onnx")
    _need("onnxruntime")
    if verify_only:
        if not output.exists():
            raise ExportError(f"--verify-only: {output} does not exist (export it first)")
        report = verify(output, flat, meta, num_obs, tolerance, seed)
    else:
        module = build_module(meta)
        load_weights(module, flat)
        model = to_onnx(module, meta)
        # the file replaces `output` only once it is written whole and verified

        def write_and_verify(tmp: Path) -> dict:
            tmp.write_bytes(model.SerializeToString())
            return verify(tmp, flat, meta, num_obs, tolerance, seed)

        report = atomic_write(output, write_and_verify)
    report["latency_s"] = latency(output, int(meta["obs_size"]), latency_calls) if latency_calls else float("nan")
    report.update(path=str(output), algorithm=meta["algo"], outputs=len(action_units(meta)))
    log(
        f"{'verified' if verify_only else 'wrote'} {output} ({meta['algo']}, {report['outputs']} outputs"
        f"{'' if meta['fixed_duration'] is None else ', fixed duration ' + str(meta['fixed_duration']) + ' s'})"
    )
    log(
        f"onnxruntime vs JAX on {report['observations']} rollout observations: max abs diff "
        f"{report['max_abs_diff']:.3g} (tolerance {tolerance:g})"
    )
    if latency_calls:
        log(f"onnxruntime latency at batch 1: median {report['latency_s'] * 1e6:.1f} us over {latency_calls} calls")
    return report
