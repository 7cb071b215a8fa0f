"""The white noise of the measured signals.

The env measures every signal of the table :mod:`lanekeep_env.signals` at each sample,
each with additive zero-mean white noise of its standard deviation
(:func:`lanekeep_env.signals.noise_std`); the observation uses the subset
``Scenario.observe``.

Noise generation is the dominant cost of a batched step, so it is done cheaply and
reproducibly: a unit-variance Gaussian sample is ``NOISE_TABLE[i]`` with ``i`` a uniform
16-bit integer taken from the env's generator (``random_raw``, four samples per 64-bit
draw, lowest 16 bits first). ``NOISE_TABLE`` holds the 65536 Gaussian quantiles at
probabilities ``(i + 1/2) / 65536``, rescaled to unit variance: the samples are
independent, exactly zero-mean and unit-variance, Gaussian to within the quantization
(tails cut at 4.3 sigma). Indices are defined per env in blocks of :func:`block_rows`
samples of M signals (``block_rows * M`` indices from ``ceil(block_rows * M / 4)`` raw
draws), one block at each reset and one more when a block is used up, so that a batched
env and N single envs draw identically. The compiled kernel (:mod:`lanekeep_env.kernel`)
draws each block's raw values as they are needed and jumps the generator past the unused
rest of the block at the next reset: the same numbers as drawing the whole block at
once, without the per-episode block (episodes with random actions use about 80 of its up
to 1024 rows).
"""

from __future__ import annotations

import numpy as np
import scipy.special

__all__ = ["NOISE_TABLE", "block_rows"]


def _noise_table() -> np.ndarray:
    q = scipy.special.ndtri((np.arange(65536) + 0.5) / 65536.0)
    q /= np.sqrt(np.mean(q * q))
    q.setflags(write=False)
    return q


#: Unit-variance Gaussian quantile table indexed by a uniform 16-bit integer.
NOISE_TABLE: np.ndarray = _noise_table()


def block_rows(scenario) -> int:
    """Samples per noise block: the whole episode (plus the reset sample), at most 1024."""
    return min(scenario.episode_steps + 1, 1024)
