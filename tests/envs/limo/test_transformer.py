"""The Transformer dynamics model: last-query trick, masking, FLOP count, batching, torch import."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.limo.transformer import DynamicsTransformer, TransformerDynamics, apply_chunked, forward_flops, init_variables


def _apply(last_query_only=True):
    """Jitted: one compile per test instead of one per operation of an eager forward."""
    return jax.jit(DynamicsTransformer(last_query_only=last_query_only).apply, static_argnames="train")


def _random_variables(seed=0):
    """Random weights and non-trivial normalisation, so every path of the arithmetic is exercised."""
    variables = init_variables(jax.random.key(seed))
    k1, k2 = jax.random.split(jax.random.key(seed + 1))
    variables["norm"] = {
        "mean": jax.random.normal(k1, (7,)) * 0.3,
        "std": jnp.exp(jax.random.normal(k2, (7,)) * 0.3),
        "out_scale": jnp.array([0.1, 3.0]),
    }
    return variables


def _windows(seed, batch):
    rng = np.random.default_rng(seed)
    window = rng.normal(size=(batch, 10, 7)).astype(np.float32)
    num_valid = rng.integers(1, 11, batch)  # 1 (fresh reset) to 10 real rows
    valid = np.arange(10)[None, :] >= 10 - num_valid[:, None]
    window = np.where(valid[..., None], window, 0.0).astype(np.float32)
    return jnp.asarray(window), jnp.asarray(valid)


def test_last_query_only_equals_full_computation():
    variables = _random_variables()
    window, valid = _windows(0, 64)
    fast = _apply(True)(variables, window, valid)
    full = _apply(False)(variables, window, valid)
    for a, b in zip(fast, full):
        a, b = np.asarray(a), np.asarray(b)
        assert np.abs(b).max() > 1e-2  # outputs are not trivially zero
        np.testing.assert_allclose(a, b, rtol=2e-6, atol=2e-6 * np.abs(b).max())


def test_padded_rows_are_ignored_and_valid_rows_are_not():
    variables = _random_variables(3)
    window, valid = _windows(1, 16)
    valid = valid.at[:, :4].set(False)  # at least four padded rows everywhere
    noise = jax.random.normal(jax.random.key(9), window.shape) * 5.0
    apply = _apply()
    base = apply(variables, window, valid)
    junk_in_padding = apply(variables, jnp.where(valid[..., None], window, noise), valid)
    np.testing.assert_allclose(base[1], junk_in_padding[1], rtol=1e-5, atol=1e-5)
    changed_history = apply(variables, window.at[:, 5].add(1.0), valid.at[:, 5].set(True))
    assert np.abs(np.asarray(changed_history[1] - base[1])).min() > 0


def _matmul_flops(fn, *args) -> int:
    """2 x multiply-adds of every dot_general in fn's traced program (nested jaxprs included): what
    the model really computes, read from its shapes rather than from a formula."""

    def walk(jaxpr):
        total = 0
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "dot_general":
                (contracting, _), _ = eqn.params["dimension_numbers"]
                lhs = eqn.invars[0].aval.shape
                total += 2 * math.prod(eqn.outvars[0].aval.shape) * math.prod(lhs[i] for i in contracting)
            for param in eqn.params.values():
                for sub in param if isinstance(param, (tuple, list)) else (param,):
                    inner = getattr(sub, "jaxpr", sub)
                    if hasattr(inner, "eqns"):
                        total += walk(inner)
        return total

    return walk(jax.make_jaxpr(fn)(*args).jaxpr)


def test_flop_count_matches_the_traced_program_and_the_issue():
    """forward_flops equals the matmul and attention FLOPs of the traced forward of one window,
    with and without the last-query trick. Catches a formula that drifts from the model (a layer,
    a projection or the trick's saving miscounted)."""
    variables = init_variables(jax.random.key(0))
    window, valid = jnp.zeros((1, 10, 7)), jnp.ones((1, 10), bool)
    for last_query_only in (True, False):
        traced = _matmul_flops(
            lambda v, w, m: DynamicsTransformer(last_query_only=last_query_only).apply(v, w, m),
            variables,
            window,
            valid,
        )
        assert forward_flops(last_query_only=last_query_only) == traced
    assert forward_flops() == pytest.approx(25.5e6, rel=0.005)  # the issue's figures
    assert forward_flops(last_query_only=False) == pytest.approx(35.6e6, rel=0.005)


def test_per_env_call_under_vmap_matches_one_batched_forward():
    variables = _random_variables(5)
    window, valid = _windows(2, 300)  # 300 envs in chunks of 128: three chunks, the last one padded
    model = TransformerDynamics(variables, chunk_size=128)
    mu_v, p_v = jax.jit(jax.vmap(model))(window, valid)
    mu_b, p_b = _apply()(variables, window, valid)
    np.testing.assert_allclose(p_v, p_b, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(mu_v, mu_b, rtol=1e-5, atol=1e-6)
    mu_1, p_1 = jax.jit(lambda m, w, v: m(w, v))(model, window[7], valid[7])  # one window, no vmap
    np.testing.assert_allclose(p_1, p_b[7], rtol=1e-5, atol=1e-5)
    chunked = jax.jit(lambda v, w, m: apply_chunked(DynamicsTransformer().apply, v, w, m, 128))(
        variables, window, valid
    )
    np.testing.assert_allclose(chunked[1], p_b, rtol=1e-5, atol=1e-5)


def test_dropout_only_in_training():
    variables = _random_variables(6)
    window, valid = _windows(4, 8)
    apply = _apply()
    a = apply(variables, window, valid, train=True, rngs={"dropout": jax.random.key(0)})
    b = apply(variables, window, valid, train=True, rngs={"dropout": jax.random.key(1)})
    c = apply(variables, window, valid)
    d = apply(variables, window, valid)
    assert np.abs(np.asarray(a[1] - b[1])).max() > 1e-4
    np.testing.assert_array_equal(c[1], d[1])


def _authors_module(torch):
    nn = torch.nn

    class SimpleTransformer(nn.Module):  # the authors' layout, attribute names included
        def __init__(self):
            super().__init__()
            self.input_fc = nn.Linear(7, 128)
            self.transformer_block = nn.TransformerEncoderLayer(128, 8, 2048, 0.1, batch_first=True)
            self.transformer_encoder = nn.TransformerEncoder(self.transformer_block, 3, enable_nested_tensor=False)
            self.output_fc = nn.Linear(128, 2)

        def forward(self, x, key_padding_mask=None):
            x = self.transformer_encoder(self.input_fc(x), src_key_padding_mask=key_padding_mask)
            out = self.output_fc(x[:, -1])
            return torch.relu(out[:, 0]), out[:, 1]

    return SimpleTransformer


def test_torch_import_matches_the_authors_module():
    torch = pytest.importorskip("torch")
    from envs.dynamics_pipeline.torch_import import convert_state_dict

    torch.manual_seed(0)
    module = _authors_module(torch)().eval()
    with torch.no_grad():  # non-zero biases and norm weights, so a mix-up of any of them shows
        for p in module.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    variables = convert_state_dict(module.state_dict())
    window, valid = _windows(5, 32)
    with torch.no_grad():
        mu_t, p_t = module(torch.from_numpy(np.asarray(window)), key_padding_mask=torch.from_numpy(~np.asarray(valid)))
    mu_j, p_j = _apply()(variables, window, valid)
    assert np.abs(p_t.numpy()).max() > 0.05
    np.testing.assert_allclose(p_j, p_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(mu_j, mu_t.numpy(), atol=1e-5)


def test_checkpoint_path_and_registered_names_reach_the_env(tmp_path):
    from envs.dynamics_pipeline.model_files import save_variables
    from envs.limo import LimoEnv
    from envs.limo.dynamics import available_dynamics, make_dynamics

    assert {"transformer", "mlp", "kinematic"} <= set(available_dynamics())
    variables = _random_variables(7)
    path = tmp_path / "model.msgpack"
    save_variables(path, variables)
    model = make_dynamics(str(path))
    window, valid = _windows(6, 4)
    one = jax.jit(lambda m, w, v: m(w, v))  # the model is a pytree: one compile serves both loads
    np.testing.assert_allclose(
        one(model, window[2], valid[2])[1], _apply()(variables, window, valid)[1][2], rtol=1e-5, atol=1e-5
    )
    orbax_dir = tmp_path / "ckpt"
    save_variables(orbax_dir, variables)
    np.testing.assert_allclose(
        one(make_dynamics(orbax_dir), window[2], valid[2])[1], one(model, window[2], valid[2])[1], rtol=1e-6, atol=1e-6
    )

    env = LimoEnv(dynamics=str(path))
    keys = jax.random.split(jax.random.key(0), 3)
    state = jax.vmap(env.reset)(keys)
    state = jax.jit(jax.vmap(env.step))(state, jnp.full((3, 3), 0.5))
    assert np.all(np.isfinite(np.asarray(state.obs)))
    assert bool(state.pipeline_state.history_valid[:, -1].all())
