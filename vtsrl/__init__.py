"""vtsrl: variable-time-step RL (MOSEAC, SEAC, SAC) for the AgileX Limo, end to end in JAX."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vtsrl")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+source"
