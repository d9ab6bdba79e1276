"""The float32 matmul roofline every benchmark is compared against, measured in the same run.

A jitted square matmul is the most a machine's XLA backend gets out of its cores; dividing a
throughput by it (or by one sample of it taken right beside the measurement, as `Roofline.sample`
allows) turns figures from runs on busy or different machines into comparable ones.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

DEFAULT_SIZE = 2048  # 17 GFLOP per call: ~0.1-0.3 s on a 2-core CPU, big enough to reach peak


class Roofline:
    """A compiled n x n float32 matmul; `sample()` times one call and returns its GFLOP/s."""

    def __init__(self, n: int = DEFAULT_SIZE):
        self.n = n
        self.flops = 2.0 * n**3
        self._a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
        self._b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
        self._f = jax.jit(lambda a, b: a @ b)
        jax.block_until_ready(self._f(self._a, self._b))  # compile and warm up

    def sample(self) -> float:
        start = time.perf_counter()
        jax.block_until_ready(self._f(self._a, self._b))
        return self.flops / (time.perf_counter() - start) / 1e9

    def paired(self, timed, repeats: int = 3, min_seconds: float = 0.0) -> list:
        """[(seconds, GFLOP/s)]: `timed()` (one measured call, returning its seconds), each followed by
        one sample, at least `repeats` times and until the timed calls add up to `min_seconds`."""
        pairs, spent = [], 0.0
        while len(pairs) < repeats or spent < min_seconds:
            seconds = timed()
            pairs.append((seconds, self.sample()))
            spent += seconds
        return pairs

    def gflops(self, repeats: int = 5) -> float:
        """Median GFLOP/s over `repeats` calls."""
        return float(np.median([self.sample() for _ in range(repeats)]))


def matmul_gflops(n: int = DEFAULT_SIZE, repeats: int = 5) -> float:
    """Median GFLOP/s of a jitted n x n float32 matmul, after warm-up."""
    return Roofline(n).gflops(repeats)
