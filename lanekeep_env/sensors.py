"""Measured signals and their white noise.

The env measures every signal of :data:`lanekeep_env.controller.SIGNALS` (``dy_S``,
``dy_T``, ``r``, ``v``, ``rho_ref``) at each sample, each with additive zero-mean white
noise of the configured standard deviation (:class:`~lanekeep_env.scenarios.Scenario`
fields ``noise_<signal>``); the observation uses the subset ``Scenario.observe``.

Noise generation is the dominant cost of a batched step, so it is done cheaply and
reproducibly: a unit-variance Gaussian sample is ``NOISE_TABLE[i]`` with ``i`` a uniform
16-bit integer taken from the env's generator (``random_raw``, four samples per 64-bit
draw). ``NOISE_TABLE`` holds the 65536 Gaussian quantiles at probabilities
``(i + 1/2) / 65536``, rescaled to unit variance: the samples are independent,
exactly zero-mean and unit-variance, Gaussian to within the quantization (tails cut at
4.3 sigma). Indices are defined per env in blocks of :func:`block_rows` samples
(:func:`draw_noise_indices`), one block at each reset and one more when a block is used
up, so that a batched env and N single envs draw identically. The compiled kernel
(:mod:`lanekeep_env.kernel`) draws each block's raw values as they are needed and jumps
the generator past the unused rest of the block at the next reset: the same numbers as
drawing the whole block at once, without the per-episode block (episodes with random
actions use about 80 of its up to 1024 rows).
"""

from __future__ import annotations

import numpy as np
import scipy.special

from .controller import SIGNALS

__all__ = ["MEASURED", "NOISE_TABLE", "block_rows", "draw_noise_indices", "noise_std"]

#: Measured signals, in this order in every noise row.
MEASURED: tuple[str, ...] = tuple(SIGNALS)


def _noise_table() -> np.ndarray:
    q = scipy.special.ndtri((np.arange(65536) + 0.5) / 65536.0)
    q /= np.sqrt(np.mean(q * q))
    q.setflags(write=False)
    return q


#: Unit-variance Gaussian quantile table indexed by a uniform 16-bit integer.
NOISE_TABLE: np.ndarray = _noise_table()


def noise_std(scenario) -> np.ndarray:
    """Standard deviations of the measured signals (:data:`MEASURED` order)."""
    return np.array([getattr(scenario, f"noise_{name}") for name in MEASURED])


def block_rows(scenario) -> int:
    """Samples per noise block: the whole episode (plus the reset sample), at most 1024."""
    return min(scenario.episode_steps + 1, 1024)


def draw_noise_indices(rng: np.random.Generator, rows: int) -> np.ndarray:
    """``rows`` x len(MEASURED) uniform 16-bit table indices from one ``random_raw`` call."""
    n = rows * len(MEASURED)
    raw = rng.bit_generator.random_raw((n + 3) // 4)
    return raw.view(np.uint16)[:n].reshape(rows, len(MEASURED))
