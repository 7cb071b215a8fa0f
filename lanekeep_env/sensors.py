"""The white noise of the measured signals.

The env measures every signal of the table :mod:`lanekeep_env.signals` at each sample,
each with additive zero-mean white noise of its standard deviation
(:func:`lanekeep_env.signals.noise_std`); the observation uses the subset
``Scenario.observe``.

Noise generation is a large part of a batched step, so it is done cheaply and
reproducibly: a unit-variance Gaussian sample is ``NOISE_TABLE[i]`` with ``i`` a uniform
16-bit integer taken from the env's generator (``random_raw``, four samples per 64-bit
draw, lowest 16 bits first). The sample has :data:`NOISE_LEVELS` = 4096 levels: the
Gaussian quantiles at probabilities ``(k + 1/2) / 4096`` of ``k = i >> 4`` (the top 12
bits of ``i``), rescaled to unit variance (:data:`NOISE_QUANTILES`; ``NOISE_TABLE`` is
their 65536-entry expansion, each level 16 times). The samples are independent, exactly
zero-mean and unit-variance, Gaussian to within the quantization: steps of at most 0.005
sigma within 2 sigma, tails cut at 3.67 sigma (a Gaussian exceeds it with probability
2.4e-4), kurtosis 2.991 (a Gaussian's: 3). 4096 levels rather than 65536 (4.3 sigma):
the kernel's table of 32 KB stays in the L1 cache, where the lookups in 512 KB cost
about 8 % of a batched step. Indices are defined per env in blocks of :func:`block_rows`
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

__all__ = ["NOISE_LEVELS", "NOISE_QUANTILES", "NOISE_SHIFT", "NOISE_TABLE", "block_rows"]

#: Levels of a noise sample, and the shift of a 16-bit index to its level.
NOISE_LEVELS, NOISE_SHIFT = 4096, 4


def _quantiles() -> np.ndarray:
    q = scipy.special.ndtri((np.arange(NOISE_LEVELS) + 0.5) / NOISE_LEVELS)
    q /= np.sqrt(np.mean(q * q))
    q.setflags(write=False)
    return q


#: The unit-variance Gaussian quantiles of the levels (the kernel's table).
NOISE_QUANTILES: np.ndarray = _quantiles()
#: The sample of each uniform 16-bit index: ``NOISE_QUANTILES[i >> NOISE_SHIFT]``.
NOISE_TABLE: np.ndarray = np.repeat(NOISE_QUANTILES, 1 << NOISE_SHIFT)
NOISE_TABLE.setflags(write=False)


def block_rows(scenario) -> int:
    """Samples per noise block: the whole episode (plus the reset sample), at most 1024."""
    return min(scenario.episode_steps + 1, 1024)
