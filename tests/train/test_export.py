"""ONNX export: round trip on a freshly trained run, the transposition mistake caught,
fixed-rate SAC's two outputs converted without JAX, bad input refused cleanly, and the closed-loop
runner equal to the JAX evaluation."""

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import onnx
import pytest
from tiny_config import TINY

from envs.limo import LimoEnv
from train import export as export_cli
from train import onnx_runner as onnx_runner_cli
from vtsrl import __version__
from vtsrl import onnx_evaluation as onnx_runner
from vtsrl import onnx_export as export
from vtsrl.config import Config
from vtsrl.networks import Actor
from vtsrl.policy import decode_action, encode_action
from vtsrl.trainer import flatten_params, train

# evaluations and checkpoints only at the end; the trend checks at the default k_update
TINY = dict(TINY, eval_every_chunks=100, checkpoint_every_chunks=100, k_update=50)
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("export") / "moseac"
    train(Config(algo="moseac", total_steps=480, **TINY), run_dir=run_dir, progress=False, tensorboard=False)
    return run_dir


@pytest.fixture(scope="module")
def exported(run):
    return export.export_run(run, latency_calls=200, log=lambda *_: None)


def _leftovers(folder: Path):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp") or p.name.endswith(".onnx"))


def test_round_trip_of_a_trained_run(run, exported):
    path = run / "policy.onnx"
    assert exported["observations"] >= 1000 and exported["max_abs_diff"] <= 1e-5
    assert _leftovers(run) == ["policy.onnx"]  # one self-contained file, no sidecar, no temporary
    onnx.checker.check_model(str(path), full_check=True)
    model = onnx.load(str(path))
    assert model.opset_import[0].version == 18
    assert [i.name for i in model.graph.input] == ["obs"] and [o.name for o in model.graph.output] == ["action"]
    dims = model.graph.input[0].type.tensor_type.shape.dim
    assert dims[0].dim_param and dims[1].dim_value == 49  # dynamic batch axis
    props = {p.key: p.value for p in model.metadata_props}
    meta = json.loads(str(np.load(run / "policy.npz")["__meta__"]))
    assert props["algorithm"] == "moseac" and props["vtsrl_version"] == __version__
    assert props["training_config_hash"] == meta["static_hash"] and props["fixed_duration_s"] == "none"
    assert [u["unit"] for u in json.loads(props["action_units"])] == ["s", "m/s", "rad"]
    assert json.loads(props["observation_layout"])[-1]["slice"] == [9, 49]

    session = export.robot_session(str(path))
    obs = export.rollout_observations(*export.load_run(run), count=64, seed=5)
    for batch in (1, 7, 64):
        (action,) = session.run(["action"], {"obs": obs[:batch]})
        assert action.shape == (batch, 3) and action.dtype == np.float32
    (action,) = session.run(["action"], {"obs": obs})
    assert np.all((action[:, 0] >= 0.02 - 1e-7) & (action[:, 0] <= 0.5 + 1e-7))  # seconds, not [-1, 1]
    assert np.ptp(action[:, 0]) > 1e-4  # the duration really depends on the observation
    assert export_cli.main(["--run", str(run), "--verify-only", "--latency-calls", "0"]) == 0


def test_a_transposed_square_layer_fails_verification(run, tmp_path, monkeypatch):
    import torch

    real = export.load_weights

    def transposes_square_layers(module, flat):
        real(module, flat)
        with torch.no_grad():
            for layer in module.layers:  # the 32 x 32 layer loads fine either way round: only numbers catch it
                if layer.weight.shape[0] == layer.weight.shape[1]:
                    layer.weight.copy_(layer.weight.T.clone())

    monkeypatch.setattr(export, "load_weights", transposes_square_layers)
    out = tmp_path / "bad.onnx"
    with pytest.raises(export.VerificationError, match="differ by"):
        export.export_run(run, output=out, latency_calls=0, log=lambda *_: None)
    assert list(tmp_path.iterdir()) == []  # nothing written, the temporary removed


def test_fixed_rate_sac_converts_without_jax_and_has_two_outputs(tmp_path):
    meta = {
        "algo": "sac",
        "hidden_sizes": [16, 16],
        "action_size": 2,
        "obs_size": 49,
        "d_min": 0.02,
        "d_max": 0.5,
        "fixed_duration": 0.05,
        "static_hash": "0123456789abcdef",
        "version": __version__,
    }
    params = Actor((16, 16), 2).init(jax.random.PRNGKey(3), jnp.zeros((1, 49)))
    np.savez(tmp_path / "policy.npz", __meta__=np.asarray(json.dumps(meta)), **flatten_params(params))
    # the conversion in a fresh interpreter: it must not need (or import) JAX
    script = textwrap.dedent(f"""
        import sys
        from vtsrl import onnx_export as export
        flat, meta = export.load_run({str(tmp_path)!r})
        module = export.build_module(meta)
        export.load_weights(module, flat)
        model = export.to_onnx(module, meta)
        open({str(tmp_path / "policy.onnx")!r}, "wb").write(model.SerializeToString())
        assert not any(m == "jax" or m.startswith("jax.") for m in sys.modules), "conversion imported jax"
    """)
    subprocess.run([sys.executable, "-c", script], cwd=ROOT, check=True, timeout=300)
    flat, meta = export.load_run(tmp_path)
    report = export.verify(tmp_path / "policy.onnx", flat, meta)
    assert report["max_abs_diff"] <= 1e-5
    model = onnx.load(str(tmp_path / "policy.onnx"))
    props = {p.key: p.value for p in model.metadata_props}
    assert props["fixed_duration_s"] == "0.05" and props["algorithm"] == "sac"
    assert [u["name"] for u in json.loads(props["action_units"])] == ["linear_velocity", "steering"]
    assert model.graph.output[0].type.tensor_type.shape.dim[1].dim_value == 2


def _copy_run(run: Path, dest: Path) -> Path:
    dest.mkdir()
    shutil.copy(run / "policy.npz", dest / "policy.npz")
    (dest / "checkpoints").mkdir()
    shutil.copy(run / "checkpoints" / "manifest.json", dest / "checkpoints" / "manifest.json")
    return dest


def _rewrite_meta(path: Path, **changes):
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = {**json.loads(str(arrays.pop("__meta__"))), **changes}
    np.savez(path, __meta__=np.asarray(json.dumps(meta)), **arrays)


def _damage(kind, folder: Path):
    npz = folder / "policy.npz"
    if kind == "no_policy":
        npz.unlink()
    elif kind == "truncated":
        npz.write_bytes(npz.read_bytes()[:300])
    elif kind == "missing_layer":
        with np.load(npz) as data:
            arrays = {k: data[k] for k in data.files if not k.endswith("Dense_1/kernel")}
        np.savez(npz, **arrays)
    elif kind == "policy_version":
        _rewrite_meta(npz, version="0.0.1")
    elif kind == "checkpoint_version":
        manifest = folder / "checkpoints" / "manifest.json"
        manifest.write_text(json.dumps({**json.loads(manifest.read_text()), "version": "0.0.1"}))


@pytest.mark.parametrize(
    "kind,message",
    [
        ("missing_folder", "does not exist"),
        ("no_policy", "incomplete: no policy.npz"),
        ("truncated", "incomplete or damaged"),
        ("missing_layer", "missing array params/MLP_0/Dense_1/kernel"),
        ("policy_version", "written by vtsrl 0.0.1, this is vtsrl"),
        ("checkpoint_version", "checkpoint in .* written by vtsrl 0.0.1"),
    ],
)
def test_bad_run_folders_are_refused_with_a_clear_message(kind, message, run, tmp_path, capsys):
    folder = tmp_path / "missing" if kind == "missing_folder" else _copy_run(run, tmp_path / "run")
    _damage(kind, folder)
    with pytest.raises(export.ExportError, match=message):
        export.export_run(folder, latency_calls=0)
    assert export_cli.main(["--run", str(folder)]) == 2
    assert "error:" in capsys.readouterr().err
    if folder.exists():
        assert _leftovers(folder) == []


def test_missing_torch_names_the_extra(run, tmp_path, monkeypatch):
    folder = _copy_run(run, tmp_path / "run")
    monkeypatch.setitem(sys.modules, "torch", None)  # makes `import torch` raise ImportError
    with pytest.raises(export.ExportError, match=r"torch is not installed.*pip install -e '\.\[export\]'"):
        export.export_run(folder, latency_calls=0)
    assert _leftovers(folder) == []


def test_closed_loop_runner_equals_the_jax_evaluation(run, exported):
    onnx_tasks = onnx_runner.run_onnx(run)
    jax_tasks = onnx_runner.run_jax(run)
    assert len(onnx_tasks["success"]) == 16
    assert onnx_runner.compare(onnx_tasks, jax_tasks) == []
    np.testing.assert_array_equal(onnx_tasks["steps"], jax_tasks["steps"])
    np.testing.assert_allclose(onnx_tasks["time"], jax_tasks["time"], atol=1e-4)
    assert np.ptp(jax_tasks["steps"]) > 0  # episodes of different lengths: the comparison has teeth
    # and equal to what the trainer recorded for the same tasks
    from vtsrl.evaluation import summarize_evaluation

    recorded = json.loads((run / "eval.json").read_text())
    ours = summarize_evaluation(onnx_tasks)
    assert ours["clean_success_rate"] == recorded["clean_success_rate"]
    np.testing.assert_equal(ours["energy_mean"], recorded["energy_mean"])  # NaN (none solved) equals NaN
    assert ours["time_mean"] == pytest.approx(recorded["time_mean"], abs=1e-4, nan_ok=True)
    off_by_one = {**onnx_tasks, "steps": onnx_tasks["steps"] + np.eye(16)[3]}
    assert len(onnx_runner.compare(off_by_one, jax_tasks)) == 1


def test_decoding_and_layout_match_the_env():
    env = LimoEnv(dynamics="kinematic", auto_reset=False)
    state = env.reset_to_goal(jax.random.PRNGKey(0), 2)
    meta = {"fixed_duration": None, "d_min": env.config.d_min, "d_max": env.config.d_max}
    actions = np.asarray([[-1.0, 0.3, -0.2], [0.25, -0.7, 0.9], [1.0, 1.0, -1.0]], np.float32)
    step = jax.jit(jax.vmap(env.step, in_axes=(None, 0)))
    nxt = step(state, jnp.asarray(actions))
    robot = decode_action(actions, meta)
    np.testing.assert_allclose(robot[:, 0], np.asarray(nxt.metrics["duration"]), rtol=0, atol=1e-7)
    np.testing.assert_allclose(robot[:, 1:], np.asarray(nxt.pipeline_state.last_command), atol=1e-7)
    np.testing.assert_allclose(encode_action(robot, meta), actions, atol=1e-6)

    # the documented layout against a real observation
    layout = export.OBS_LAYOUT
    assert [e["slice"][0] for e in layout[1:]] == [e["slice"][1] for e in layout[:-1]] and layout[-1]["slice"][1] == 49
    obs, limo = np.asarray(nxt.obs[1]), jax.tree.map(lambda x: np.asarray(x[1]), nxt.pipeline_state)
    np.testing.assert_allclose(obs[0:2] * 1.5, [limo.pose.x, limo.pose.y], atol=1e-6)
    np.testing.assert_allclose(obs[2:4] * 1.5, env.goals[2], atol=1e-6)
    assert obs[4] == pytest.approx(float(limo.pose.v))
    assert obs[5] * np.pi == pytest.approx(float(limo.pose.theta), abs=1e-5)
    assert obs[6] == pytest.approx((robot[1, 0] - 0.02) / 0.48, abs=1e-6)
    np.testing.assert_allclose(obs[7:9], robot[1, 1:], atol=1e-7)
    ray0 = obs[9:11] * 1.5 - obs[0:2] * 1.5  # ray 0 points along the heading
    assert np.arctan2(ray0[1], ray0[0]) == pytest.approx(float(limo.pose.theta), abs=1e-4)
    ray1 = obs[11:13] * 1.5 - obs[0:2] * 1.5  # ray 1 is 18 degrees counter-clockwise of it
    turn = np.arctan2(ray1[1], ray1[0]) - float(limo.pose.theta)
    assert (turn + np.pi) % (2 * np.pi) - np.pi == pytest.approx(np.pi / 10, abs=1e-4)


@pytest.mark.parametrize("damage", ["truncated", "zeroed"])
def test_a_damaged_onnx_policy_is_refused_naming_the_file(run, exported, tmp_path, capsys, damage):
    folder = shutil.copytree(run, tmp_path / "run")
    onnx = folder / export.ONNX_FILE
    data = onnx.read_bytes()
    onnx.write_bytes(data[: len(data) // 3] if damage == "truncated" else bytes(len(data)))
    assert onnx_runner_cli.main(["--run", str(folder), "--no-compare"]) == 2
    err = capsys.readouterr().err
    assert "policy.onnx" in err and "not a readable ONNX policy" in err


def test_a_damaged_config_json_is_refused_by_the_onnx_runner(run, exported, tmp_path, capsys):
    folder = shutil.copytree(run, tmp_path / "run")
    (folder / "config.json").write_text('{"config": {"algo": ')
    assert onnx_runner_cli.main(["--run", str(folder), "--no-compare"]) == 2
    assert "config.json is damaged" in capsys.readouterr().err


def test_the_onnx_policy_acts_on_a_good_observation_and_refuses_a_nan(run, exported):
    from vtsrl.onnx_policy import ObservationError, OnnxPolicy

    policy = OnnxPolicy(run / export.ONNX_FILE)
    obs = np.zeros(49, np.float32)
    action = policy.act(obs)
    assert action.shape == (1, 3) and np.isfinite(action).all()
    assert 0.02 <= action[0, 0] <= 0.5  # the duration, in seconds
    obs[0] = np.nan
    with pytest.raises(ObservationError, match=r"obs\[0\] \(position\)"):
        policy.act(obs)


@pytest.mark.parametrize("change", ["layout", "timing"])
def test_an_onnx_file_of_another_layout_or_without_timing_is_refused_naming_it(run, exported, tmp_path, change):
    import onnx

    from vtsrl.onnx_policy import OnnxPolicy
    from vtsrl.policy import PolicyFileError

    model = onnx.load(str(run / export.ONNX_FILE))
    props = {p.key: p.value for p in model.metadata_props}
    if change == "layout":
        layout = json.loads(props["observation_layout"])
        props["observation_layout"] = json.dumps(layout[::-1])  # the same entries in another order
    else:
        del props["d_min_s"]
    del model.metadata_props[:]
    for key, value in props.items():
        model.metadata_props.add(key=key, value=value)
    path = tmp_path / "other.onnx"
    onnx.save(model, str(path))
    with pytest.raises(PolicyFileError, match="other.onnx.*(observation layout|timing metadata)"):
        OnnxPolicy(path)


def test_the_controller_core_sees_what_the_env_sees_and_drives_it_as_the_evaluation_does(run, exported):
    """Closed loop: the controller (virtual scan, its own observation, stop rules) drives the
    evaluation env through the exported ONNX policy. Its observation equals the env's at every
    step, and each task ends as the JAX evaluation of the same policy ends it."""
    import jax

    from envs.limo.kinematics import WHEELBASE_M, arc_end
    from vtsrl.controller import Controller
    from vtsrl.evaluation import task_set
    from vtsrl.onnx_policy import OnnxPolicy
    from vtsrl.policy import encode_action

    _, meta = export.load_run(run)
    config = onnx_runner.run_config(run)
    env = onnx_runner.run_eval_env(config)
    policy = OnnxPolicy(run / export.ONNX_FILE)
    assert (policy.d_min, policy.d_max, policy.fixed_duration) == (meta["d_min"], meta["d_max"], meta["fixed_duration"])
    jax_tasks = onnx_runner.run_jax(run, num_tasks=8)
    keys, goals = task_set(config.eval_seed, 8, env.num_goals)
    step = jax.jit(env.step)
    worst = 0.0
    for i in range(8):
        state = env.reset_to_goal(keys[i], goals[i])
        goal = np.asarray(env.goals)[int(goals[i])]
        # the timing as the ROS node takes it: from the exported file's own metadata
        controller = Controller(policy, goal, d_min=policy.d_min, d_max=policy.d_max,
                                fixed_duration=policy.fixed_duration)  # fmt: skip
        t, steps, reached = 0.0, 0, False
        pose = state.pipeline_state.pose
        controller.on_pose(t, float(pose.x), float(pose.y), float(pose.theta))
        while steps < config.max_episode_steps:
            decision = controller.decide(t)
            if decision.stop:
                reached = decision.reason == "goal reached"
                break
            worst = max(worst, float(np.abs(decision.obs - np.asarray(state.obs)).max()))
            before = state.pipeline_state.pose
            state = step(state, jnp.asarray(encode_action([decision.hold, decision.v, decision.steering], meta)))
            pose = state.pipeline_state.pose
            # the tracker's poses: one halfway along the step's arc (so no heading change between two
            # poses reaches half a circle), then the step's end
            turn = float(pose.v) * decision.hold / WHEELBASE_M * np.tan(decision.steering)
            half = arc_end(float(before.x), float(before.y), float(before.theta), float(pose.v) * decision.hold / 2,
                           turn / 2, xp=np)  # fmt: skip
            controller.on_pose(t + decision.hold / 2, *half, float(before.theta) + turn / 2)
            controller.on_pose(t + decision.hold, float(pose.x), float(pose.y), float(pose.theta))
            t, steps = t + decision.hold, steps + 1
            if bool(state.done) and not bool(state.metrics["success"]):
                break  # the env ended the task (a line or the boundary): a failure either way
        if not reached and bool(state.metrics["success"]):
            reached = True  # the step that reached the goal; the controller would stop on its next pose
        assert reached == (jax_tasks["success"][i] > 0.5), f"task {i}"
        if reached:
            assert steps == jax_tasks["steps"][i], f"task {i}"
    assert worst < 1e-4


def test_an_export_on_a_full_disk_keeps_the_earlier_onnx_and_says_so(run, exported, tmp_path, monkeypatch, capsys):
    import errno

    from vtsrl import files

    folder = shutil.copytree(run, tmp_path / "run")
    before = (folder / export.ONNX_FILE).read_bytes()
    real = files.atomic_write

    def full(path, write, suffix=".tmp"):
        def half_then_full(tmp):
            tmp.write_bytes(b"\x08\x07")
            raise OSError(errno.ENOSPC, "No space left on device", str(tmp))

        return real(path, half_then_full, suffix)

    monkeypatch.setattr(export, "atomic_write", full)
    assert export_cli.main(["--run", str(folder), "--latency-calls", "0"]) == 1
    assert "No space left" in capsys.readouterr().err
    assert (folder / export.ONNX_FILE).read_bytes() == before and _leftovers(folder) == [export.ONNX_FILE]
