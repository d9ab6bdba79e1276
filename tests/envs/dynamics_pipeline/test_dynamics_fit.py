"""Physics-in-the-loss fitting, freezing, fine-tuning, checkpoints and distillation (small and fast)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy_reference import arc_displacement

from envs.dynamics_pipeline import distill, robot_sim
from envs.dynamics_pipeline import dynamics_data as dd
from envs.dynamics_pipeline import dynamics_fit as df
from envs.limo import mlp_dynamics
from envs.limo.kinematics import GRAVITY, MASS_KG, WHEELBASE_M

SMALL = df.FitConfig(max_epochs=6, patience=3, batch_size=64)


@pytest.fixture(scope="module")
def windows():
    data = robot_sim.generate(3_000, seed=5, num_robots=8)
    return dd.split(dd.make_windows(data))


def _mlp_variables(key, train):
    v = mlp_dynamics.DynamicsMLP(hidden=(32, 32)).init(key, jnp.asarray(train.window[:1]), jnp.asarray(train.valid[:1]))
    return {"params": v["params"], "norm": df.input_stats(train)}


def test_loss_applies_the_ackermann_step_to_the_last_row():
    rng = np.random.default_rng(0)
    rows = rng.uniform([-1, -1, -1, -3, 0.02, -1, -1], [1, 1, 1, 3, 0.5, 1, 1], (20, 7)).astype(np.float32)
    mu, power = rng.uniform(0, 0.1, 20).astype(np.float32), rng.normal(0, 3, 20).astype(np.float32)
    x, y, v, th, dt, vt, de = rows.T.astype(np.float64)
    v_new = v + (power / MASS_KG + (vt - v) / dt - mu * GRAVITY) * dt
    expected = np.stack(arc_displacement(th, v_new * dt, np.tan(de) / WHEELBASE_M), 1)
    np.testing.assert_allclose(df.predicted_displacement(jnp.asarray(rows), mu, power), expected, atol=2e-6)
    # The window's last row drives the step; earlier rows do not.
    window = np.zeros((20, 10, 7), np.float32)
    window[:, -1] = rows
    window[:, 0] = rows[::-1]
    valid = np.ones((20, 10), bool)
    const = lambda variables, w, m, train=False, key=None: (jnp.asarray(mu), jnp.asarray(power))
    err = df.squared_errors(const, None, jnp.asarray(window), valid, jnp.asarray(expected, jnp.float32))
    assert float(jnp.max(err)) < 1e-10


def test_required_power_inverts_the_step():
    """The targets are the Ackermann step's displacements computed here in float64 NumPy (not by
    the module's own predicted_displacement). Straight rows (delta = 0) invert exactly; with
    steering the turn is taken at V_target, an error measured at <= 2e-5 W on these rows."""
    rng = np.random.default_rng(1)
    n = 200
    rows = rng.uniform([-1, -1, -1, -3, 0.02, 0.2, -0.3], [1, 1, 1, 3, 0.5, 1, 0.3], (n, 7))
    power = rng.normal(0, 0.5, n)

    def inverted(rows):
        x, y, v, th, dt, vt, de = rows.T
        v_new = v + (power / MASS_KG + (vt - v) / dt) * dt
        disp = np.stack(arc_displacement(th, v_new * dt, np.tan(de) / WHEELBASE_M), 1)
        window = np.zeros((n, 10, 7))
        window[:, -1] = rows
        return df.required_power(dd.Windows(window, np.ones((n, 10), bool), disp))

    straight = rows.copy()
    straight[:, 6] = 0.0
    np.testing.assert_allclose(inverted(straight), power, atol=1e-9)
    np.testing.assert_allclose(inverted(rows), power, atol=3e-5)


def test_nominal_model_is_mu_zero_power_zero(windows):
    _, _, test = windows
    last = test.window[:, -1].astype(np.float64)
    disp = np.stack(arc_displacement(last[:, 3], last[:, 5] * last[:, 4], np.tan(last[:, 6]) / WHEELBASE_M), 1)
    expected = np.sqrt(np.mean(np.sum((disp - test.target) ** 2, 1))) * 1e3
    assert df.rmse_mm(df.evaluate(df.nominal_apply, None, test, chunk=64)) == pytest.approx(expected, rel=1e-4)


def test_fit_lowers_the_loss_and_checkpoints_the_best_epoch(windows, tmp_path):
    from envs.limo.dynamics_models import load_variables

    train, val, _ = windows
    variables = _mlp_variables(jax.random.key(0), train)
    before = float(np.mean(df.evaluate(mlp_dynamics.MLP_APPLY, variables, val))) / 2
    result = df.fit(
        mlp_dynamics.MLP_APPLY, variables, train, val, jax.random.key(1), SMALL, checkpoint_dir=tmp_path / "best"
    )
    assert result.best_val_loss < 0.7 * before
    assert result.best_val_loss == min(v for _, v in result.history)
    restored = load_variables(tmp_path / "best")
    after = float(np.mean(df.evaluate(mlp_dynamics.MLP_APPLY, restored, val))) / 2
    assert after == pytest.approx(result.best_val_loss, rel=1e-5)


def _never_improving():
    """A model with nothing to train (its output ignores its one parameter) and windows for it."""
    rng = np.random.default_rng(0)
    window = rng.normal(size=(256, 10, 7)).astype(np.float32)
    window[:, :, 4] = 0.1  # a valid duration
    w = dd.Windows(window, np.ones((256, 10), bool), rng.normal(size=(256, 2)).astype(np.float32) * 1e-3)
    fixed = lambda variables, window, valid, train=False, key=None: (
        0.0 * variables["params"]["b"][0] + jnp.zeros(window.shape[0]),
        jnp.zeros(window.shape[0]),
    )
    return fixed, {"params": {"b": jnp.full(1, 0.25)}, "norm": {"scale": jnp.ones(1)}}, w


def test_early_stopping_waits_patience_epochs():
    fixed, variables, w = _never_improving()
    result = df.fit(fixed, variables, w, w, jax.random.key(0), df.FitConfig(max_epochs=50, patience=4))
    assert result.epochs == 4


def test_a_fit_that_never_improves_still_writes_its_checkpoint(tmp_path, capsys):
    """The caller (the fit command, then train --dynamics) reads the file: with no better epoch the
    starting variables are the best found, and they are what is written."""
    from envs.limo.dynamics_models import load_variables

    fixed, variables, w = _never_improving()
    out = tmp_path / "model.msgpack"
    df.fit(fixed, variables, w, w, jax.random.key(0), df.FitConfig(max_epochs=2, patience=4), checkpoint_dir=out)
    assert np.asarray(load_variables(out)["params"]["b"]).tolist() == [0.25]
    assert "no epoch improved" in capsys.readouterr().err


def test_frozen_groups_get_no_update_and_no_weight_decay(windows):
    train, _, _ = windows
    variables = _mlp_variables(jax.random.key(2), train)
    trainable = {name: jax.tree.map(lambda _: name == "output", sub) for name, sub in variables["params"].items()}
    tx = df.make_optimizer(df.FitConfig(), trainable)
    epoch = df.make_epoch(mlp_dynamics.MLP_APPLY, tx, 64)
    params, _, _ = epoch(
        variables["params"],
        tx.init(variables["params"]),
        {"norm": variables["norm"]},
        df.to_device(train),
        jax.random.key(3),
    )
    for name in ("hidden_0", "hidden_1"):
        for a, b in zip(jax.tree.leaves(params[name]), jax.tree.leaves(variables["params"][name])):
            np.testing.assert_array_equal(a, b)
    assert not np.array_equal(params["output"]["kernel"], variables["params"]["output"]["kernel"])


def test_fine_tune_unfreezes_one_group_per_stage_and_keeps_the_best(windows):
    train, val, _ = windows
    base = df.fit(
        mlp_dynamics.MLP_APPLY,
        _mlp_variables(jax.random.key(4), train),
        train,
        val,
        jax.random.key(5),
        df.FitConfig(max_epochs=2),
    ).variables
    shifted = robot_sim.generate(1_500, seed=6, robot=robot_sim.SHIFTED_ROBOT, num_robots=8)
    s_train, s_val, _ = dd.split(dd.make_windows(shifted))
    before = float(np.mean(df.evaluate(mlp_dynamics.MLP_APPLY, base, s_val))) / 2
    result, stages = df.fine_tune(
        mlp_dynamics.MLP_APPLY, base, s_train, s_val, jax.random.key(6), SMALL, order=("output", "hidden_1", "hidden_0")
    )
    assert [g for g, _, _ in stages] == [("output",), ("output", "hidden_1"), ("output", "hidden_1", "hidden_0")]
    assert result.best_val_loss == min(loss for _, loss, _ in stages) < before


def test_distilled_mlp_tracks_the_teacher(windows):
    from envs.limo.transformer import init_variables

    train, val, _ = windows
    teacher = init_variables(jax.random.key(7))
    teacher["norm"] = df.input_stats(train)
    val = val.take(slice(0, 200))
    result = distill.distill(
        teacher,
        train.take(slice(0, 640)),
        val,
        jax.random.key(8),
        df.FitConfig(max_epochs=8, batch_size=64, patience=3),
    )
    # Better than the best constant prediction of the teacher's outputs (their variance, in the
    # units of out_scale that the distillation loss uses).
    out = np.stack([np.asarray(o) for o in distill.batched_apply(df.TRANSFORMER_APPLY, teacher, val)], 1)
    constant_loss = np.mean(np.var(out, axis=0) / np.asarray(teacher["norm"]["out_scale"]) ** 2)
    assert result.best_val_loss < 0.5 * constant_loss


@pytest.mark.parametrize("name", ["transformer", "mlp"])
def test_bundled_models_beat_the_nominal_model_on_fresh_robot_data(name):
    """The shipped assets, on data of a seed they were not trained on. The issue's target for the
    Transformer is <= 0.3 x nominal; the MLP, distilled from it, is held to 0.35 x."""
    from envs.limo.dynamics_models import BUNDLED_MLP, BUNDLED_TRANSFORMER, load_variables

    path = BUNDLED_TRANSFORMER if name == "transformer" else BUNDLED_MLP
    assert path.stat().st_size < 5e6  # a few MB at most
    variables = load_variables(path)
    fresh = dd.make_windows(robot_sim.generate(2_000, seed=12345, num_robots=16))
    apply = df.TRANSFORMER_APPLY if name == "transformer" else mlp_dynamics.MLP_APPLY
    model = df.rmse_mm(df.evaluate(apply, variables, fresh))
    nominal = df.rmse_mm(df.evaluate(df.nominal_apply, None, fresh))
    assert model < (0.3 if name == "transformer" else 0.35) * nominal
