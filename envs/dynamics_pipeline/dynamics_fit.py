"""Fitting a dynamics model with the physics in the loss, and fine-tuning it by progressive unfreezing.

Loss (paper, Definition def:transformer): the model's (mu_k, P) go through the Ackermann step, and
the MSE of the predicted next position against the recorded one is minimised. The step applied is
the window's *last* row, the one whose next position is the target (the original applies it to the
first row: a fault). Positions enter as displacements from the last row (float64 on the host, then
float32), so float32 does not spend its precision on the absolute position.

One epoch is one jitted call: a permutation, then `lax.scan` over its batches.
"""

import dataclasses
import functools
import math
import sys
import time
from pathlib import Path
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from tqdm.auto import tqdm

from envs.dynamics_pipeline.dynamics_data import Windows
from envs.dynamics_pipeline.model_files import save_variables
from envs.limo.kinematics import GRAVITY, MASS_KG, WHEELBASE_M, Pose, ackermann_step
from envs.limo.transformer import DynamicsTransformer, init_variables

ApplyFn = Callable  # (variables, window (B,10,7), valid (B,10), train, key) -> (mu_k (B,), P (B,))


@dataclasses.dataclass(frozen=True)
class FitConfig:
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    batch_size: int = 64
    max_epochs: int = 200
    patience: int = 10
    eval_chunk: int = 500
    max_seconds: Optional[float] = None  # wall-clock budget: no epoch starts that would end past it


@struct.dataclass
class FitResult:
    variables: dict  # best-validation variables
    best_val_loss: float
    epochs: int
    history: tuple  # ((train_loss, val_loss), ...) per epoch, losses in m^2


def predicted_displacement(last_row, mu_k, power):
    """Ackermann step of the window's last row (B, 7) from the origin -> (B, 2) displacement."""
    zero = jnp.zeros_like(last_row[:, 0])
    pose = Pose(x=zero, y=zero, v=last_row[:, 2], theta=last_row[:, 3])
    new = ackermann_step(pose, last_row[:, 4], last_row[:, 5], last_row[:, 6], mu_k, power)
    return jnp.stack([new.x, new.y], axis=1)


def squared_errors(apply_fn: ApplyFn, variables, window, valid, target, train=False, key=None):
    """(B,) squared Euclidean error of the predicted next position, m^2."""
    mu_k, power = apply_fn(variables, window, valid, train, key)
    return jnp.sum((predicted_displacement(window[:, -1], mu_k, power) - target) ** 2, axis=1)


def to_device(w: Windows) -> Windows:
    return jax.tree.map(jnp.asarray, w)


def evaluate(apply_fn: ApplyFn, variables, data: Windows, chunk: int = 500) -> jnp.ndarray:
    """Per-sample squared position errors (N,) in m^2, in chunks of `chunk` windows."""
    return _evaluate(apply_fn, chunk, variables, to_device(data))


@functools.partial(jax.jit, static_argnums=(0, 1))
def _evaluate(apply_fn, chunk, variables, data: Windows):
    n = data.window.shape[0]
    m = -(-n // chunk)
    pad = m * chunk - n
    padded = jax.tree.map(lambda a: jnp.pad(a, [(0, pad)] + [(0, 0)] * (a.ndim - 1)), data)
    padded = padded.replace(valid=padded.valid.at[n:, -1].set(True))
    chunks = jax.tree.map(lambda a: a.reshape(m, chunk, *a.shape[1:]), padded)
    errs = jax.lax.map(lambda c: squared_errors(apply_fn, variables, c.window, c.valid, c.target), chunks)
    return errs.reshape(-1)[:n]


def rmse_mm(squared_errors_m2) -> float:
    return float(np.sqrt(np.mean(np.asarray(squared_errors_m2))) * 1000.0)


def nominal_apply(variables, window, valid, train=False, key=None):
    """The nominal model (mu_k = 0, P = 0) in the ApplyFn signature."""
    del variables, valid, train, key
    zero = jnp.zeros(window.shape[0], window.dtype)
    return zero, zero


def required_power(data: Windows, mu_k: float = 0.0) -> np.ndarray:
    """The P that makes the Ackermann step of each window's last row land on its target, given mu_k.

    The step drives an arc of curvature k = tan(delta) / L whose chord c points along the mean
    heading, so its length is 2 arcsin(k c / 2) / k (turns up to a half circle), V_new is that
    length over dt (negative where the chord points back against the mean heading), and
    P = M * ((V_new - V_target) / dt + mu_k * g).
    """
    last = data.window[:, -1].astype(np.float64)
    v_target, dt = last[:, 5], last[:, 4]
    target = data.target.astype(np.float64)
    chord = np.linalg.norm(target, axis=1)
    k = np.tan(last[:, 6]) / WHEELBASE_M
    bent = np.abs(k * chord) > 1e-9
    length = np.where(bent, 2.0 * np.arcsin(np.clip(0.5 * k * chord, -1.0, 1.0)) / np.where(bent, k, 1.0), chord)
    forward = (
        np.cos(last[:, 3] + 0.5 * k * length) * target[:, 0] + np.sin(last[:, 3] + 0.5 * k * length) * target[:, 1]
    )
    backward = (
        np.cos(last[:, 3] - 0.5 * k * length) * target[:, 0] + np.sin(last[:, 3] - 0.5 * k * length) * target[:, 1]
    )
    v_new = np.where(forward >= -backward, length, -length) / dt
    return MASS_KG * ((v_new - v_target) / dt + mu_k * GRAVITY)


def input_stats(data: Windows) -> dict:
    """Mean and std of each input feature over valid rows, and the output scales.

    out_scale: P in units of the robust spread (1.4826 x MAD, which the long tails of short
    durations do not inflate) of the power the data asks for (`required_power`); mu_k gets the
    scale with the same effect on the acceleration, P / (M g).
    """
    rows = data.window[data.valid].astype(np.float64)
    mean = rows.mean(axis=0)
    std = np.maximum(rows.std(axis=0), 1e-3)
    power = required_power(data)
    p_scale = max(1.4826 * np.median(np.abs(power - np.median(power))), 1e-3)
    return {
        "mean": jnp.asarray(mean, jnp.float32),
        "std": jnp.asarray(std, jnp.float32),
        "out_scale": jnp.asarray([p_scale / (MASS_KG * GRAVITY), p_scale], jnp.float32),
    }


def make_optimizer(cfg: FitConfig, trainable: Optional[dict] = None):
    """AdamW; with a `trainable` tree of bools, frozen leaves get no update and no weight decay."""
    adamw = optax.adamw(cfg.learning_rate, weight_decay=cfg.weight_decay)
    if trainable is None:
        return adamw
    labels = jax.tree.map(lambda t: "train" if t else "frozen", trainable)
    return optax.multi_transform({"train": adamw, "frozen": optax.set_to_zero()}, labels)


def make_epoch(apply_fn: ApplyFn, tx, batch_size: int, loss_fn=None):
    """Jitted (params, opt_state, fixed, data, key) -> (params, opt_state, mean train loss).

    `fixed` holds the non-trained variable collections (the normalisation). The batches are a
    random permutation of the data (the remainder short of a batch is left out for this epoch).
    """

    def default_loss(variables, batch: Windows, key):
        return (
            jnp.mean(squared_errors(apply_fn, variables, batch.window, batch.valid, batch.target, train=True, key=key))
            / 2.0
        )  # per coordinate, as torch's MSELoss

    loss_fn = loss_fn or default_loss

    @jax.jit
    def epoch(params, opt_state, fixed, data, key):
        n = jax.tree.leaves(data)[0].shape[0]
        num_batches = n // batch_size
        perm_key, seed_key = jax.random.split(key)
        order = jax.random.permutation(perm_key, n)[: num_batches * batch_size].reshape(num_batches, batch_size)
        # Dropout keys from the "rbg" generator: threefry bits for ~4M dropout draws per step cost
        # about a third of a training step on this CPU.
        seed = jax.random.randint(seed_key, (), 0, jnp.iinfo(jnp.int32).max)
        step_keys = jax.random.split(jax.random.key(seed, impl="rbg"), num_batches)

        def step(carry, xs):
            params, opt_state = carry
            idx, k = xs
            batch = jax.tree.map(lambda a: a[idx], data)
            loss, grads = jax.value_and_grad(lambda p: loss_fn({"params": p, **fixed}, batch, k))(params)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), (order, step_keys))
        return params, opt_state, jnp.mean(losses)

    return epoch


def fit(
    apply_fn: ApplyFn,
    variables: dict,
    train: Windows,
    val: Windows,
    key,
    cfg: FitConfig = FitConfig(),
    trainable: Optional[dict] = None,
    checkpoint_dir=None,
    desc: str = "fit",
    loss_fn=None,
    val_loss_fn=None,
) -> FitResult:
    """Train with early stopping on the validation loss; the best epoch is kept (and saved with orbax).

    val_loss_fn(variables, val) -> float defaults to the position MSE (m^2, per coordinate).
    """

    params = variables["params"]
    fixed = {k: v for k, v in variables.items() if k != "params"}
    tx = make_optimizer(cfg, trainable)
    opt_state = tx.init(params)
    epoch_fn = make_epoch(apply_fn, tx, cfg.batch_size, loss_fn)
    train_dev = to_device(train)
    val_loss_fn = val_loss_fn or (lambda v, d: float(np.mean(evaluate(apply_fn, v, d, cfg.eval_chunk))) / 2.0)
    best = val_loss_fn(variables, val)
    best_vars, history, since_best = variables, [], 0
    bar = tqdm(range(cfg.max_epochs), desc=desc, unit="epoch", dynamic_ncols=True)
    epochs, saved = 0, False
    start = time.monotonic()
    for _ in bar:
        epoch_start = time.monotonic()
        key, epoch_key = jax.random.split(key)
        params, opt_state, train_loss = epoch_fn(params, opt_state, fixed, train_dev, epoch_key)
        current = {"params": params, **fixed}
        val_loss = val_loss_fn(current, val)
        epochs += 1
        history.append((float(train_loss), val_loss))
        if val_loss < best:
            best, best_vars, since_best = val_loss, current, 0
            if checkpoint_dir is not None:
                save_variables(Path(checkpoint_dir), best_vars)
                saved = True
        else:
            since_best += 1
        if loss_fn is None:  # the position MSE: show it as RMSE in mm
            bar.set_postfix(
                train_rmse_mm=f"{math.sqrt(2 * float(train_loss)) * 1e3:.2f}",
                val_rmse_mm=f"{math.sqrt(2 * val_loss) * 1e3:.2f}",
                best=f"{math.sqrt(2 * best) * 1e3:.2f}",
            )
        else:
            bar.set_postfix(train_loss=f"{float(train_loss):.3g}", val_loss=f"{val_loss:.3g}", best=f"{best:.3g}")
        if since_best >= cfg.patience:
            break
        now = time.monotonic()
        if cfg.max_seconds is not None and (now - start) + (now - epoch_start) > cfg.max_seconds:
            break  # the next epoch, as long as this one, would end past the budget
    bar.close()
    if checkpoint_dir is not None and not saved:
        # No epoch beat the starting variables: they are the best found, and the caller reads the file.
        print(f"{desc}: no epoch improved on the starting model's validation loss; saving it", file=sys.stderr)
        save_variables(Path(checkpoint_dir), best_vars)
    return FitResult(variables=best_vars, best_val_loss=best, epochs=epochs, history=tuple(history))


# The paper's unfreezing order: the output layer first, then one more layer at a time toward the input.
TRANSFORMER_UNFREEZE_ORDER = ("output_fc", "layer_2", "layer_1", "layer_0", "input_fc")
UNFREEZES_WITH = {"position_embedding": "input_fc"}  # parameters outside the order, and the stage they join


def fine_tune(
    apply_fn: ApplyFn,
    variables: dict,
    train: Windows,
    val: Windows,
    key,
    cfg: FitConfig = FitConfig(),
    order=TRANSFORMER_UNFREEZE_ORDER,
    checkpoint_dir=None,
    desc: str = "fine-tune",
) -> tuple[FitResult, list]:
    """Progressive unfreezing: stage k trains the last k+1 groups of `order`, each stage with early
    stopping and starting from the best so far; the lowest validation loss over all stages wins.
    `cfg.max_seconds` bounds the whole fine-tune: a stage gets what the earlier ones left.
    Returns (result, [(stage groups, best val loss, epochs), ...])."""
    stages = []
    best = None
    current = variables
    total_epochs = 0
    deadline = None if cfg.max_seconds is None else time.monotonic() + cfg.max_seconds
    for k in range(1, len(order) + 1):
        if deadline is not None and time.monotonic() >= deadline:
            break  # the budget is spent: the stages so far stand
        groups = order[:k]
        trainable = {
            name: jax.tree.map(lambda _: UNFREEZES_WITH.get(name, name) in groups, sub)
            for name, sub in variables["params"].items()
        }
        key, stage_key = jax.random.split(key)
        stage_cfg = cfg if deadline is None else dataclasses.replace(cfg, max_seconds=deadline - time.monotonic())
        result = fit(
            apply_fn,
            current,
            train,
            val,
            stage_key,
            stage_cfg,
            trainable=trainable,
            desc=f"{desc} [{'+'.join(groups)}]",
        )
        total_epochs += result.epochs
        stages.append((groups, result.best_val_loss, result.epochs))
        if best is None or result.best_val_loss < best.best_val_loss:
            best = result
            if checkpoint_dir is not None:
                save_variables(Path(checkpoint_dir), best.variables)
        current = best.variables
    return best.replace(epochs=total_epochs), stages


def transformer_apply(last_query_only: bool = True) -> ApplyFn:
    model = DynamicsTransformer(last_query_only=last_query_only)

    def apply(variables, window, valid, train=False, key=None):
        rngs = {"dropout": key} if train else None
        return model.apply(variables, window, valid, train=train, rngs=rngs)

    return apply


# A module-level instance so that jit caches (keyed on the function) are shared between calls.
TRANSFORMER_APPLY = transformer_apply()


def init_transformer(key, stats: dict) -> dict:
    """Fresh variables with the data's statistics; the output layer starts near zero, i.e. near the
    nominal model, so the first epochs refine it instead of undoing a random offset."""

    variables = init_variables(key)
    params = dict(variables["params"])
    head = dict(params["output_fc"])
    head["kernel"] = head["kernel"] * 0.1
    params["output_fc"] = head
    return {"params": params, "norm": dict(stats)}
