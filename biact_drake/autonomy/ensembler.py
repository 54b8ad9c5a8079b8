"""ACT's temporal ensembling of overlapping action chunks (Zhao et al. 2023), torch-free.

Every step, the executed action is a weighted average of what every still-valid chunk says about
that step. A chunk predicted at step s covers steps s .. s+k-1. At step t the candidates are the
chunks still covering t, oldest first, weighted w_i = exp(−m·i) with i = 0 for the oldest,
normalised to sum to 1 (m = 0.01 in ACT: older predictions weigh slightly more). A negative m
weighs the newer predictions more (m = −0.05 over k = 100: the newest chunk 141 times the
oldest), so what the policy sees now, a rising τ̂ say, reaches the command sooner; the price is
the smoothing that ensembling exists for.

The average is kept online, as running sums per future step (LeRobot's ACT does the same): a
chunk's entry for a step that i earlier chunks already cover is added with weight w_i. Its whole
state is two arrays, ``sums`` (k, D) and ``counts`` (k,), so a Drake system can keep it in its
context (:mod:`biact_drake.policy.system`), and a context clone carries the ensembler with it.
"""

from __future__ import annotations

import math

import numpy as np

# The largest exponent of a weight, −m·i: exp(700) is a finite double, exp(710) is not.
MAX_LOG_WEIGHT = 700.0


def check_rate(chunk_size: int, m: float) -> None:
    """Raises ValueError unless chunks of ``chunk_size`` can be ensembled at rate ``m``."""
    if chunk_size <= 0:
        raise ValueError(f"chunk_size must be positive, got {chunk_size}")
    # exp(−m·(k − 1)) must stay a float: m >= −700 / (k − 1) (−7 at k = 101).
    if not math.isfinite(m) or -m * (chunk_size - 1) > MAX_LOG_WEIGHT:
        raise ValueError(
            f"the ensembling rate m must be finite and >= {-MAX_LOG_WEIGHT / max(chunk_size - 1, 1):g} "
            f"for chunks of {chunk_size}, got {m}"
        )


class TemporalEnsembler:
    """Call :meth:`step` once per control step, with the chunk predicted at that step or None."""

    def __init__(self, chunk_size: int, m: float = 0.01, action_dim: int | None = None):
        check_rate(chunk_size, m)
        self.chunk_size = chunk_size
        self.m = m
        # w_i for the i-th chunk to cover a step, and their running totals W_n = w_0 + ... + w_{n-1}.
        self._weights = np.exp(-m * np.arange(chunk_size))
        self._totals = np.concatenate([[0.0], np.cumsum(self._weights)])
        self.sums: np.ndarray | None = None if action_dim is None else np.zeros((chunk_size, action_dim))
        self.counts = np.zeros(chunk_size, dtype=np.int64)

    def reset(self) -> None:
        self.counts[:] = 0
        if self.sums is not None:
            self.sums[:] = 0.0

    def set_state(self, sums: np.ndarray, counts: np.ndarray) -> None:
        """Adopts a saved state (the arrays of :attr:`sums` and :attr:`counts`), copying it."""
        sums, counts = np.asarray(sums, dtype=np.float64), np.asarray(counts)
        if sums.ndim != 2 or sums.shape[0] != self.chunk_size or counts.shape != (self.chunk_size,):
            raise ValueError(f"an ensembler state is ({self.chunk_size}, D) sums and ({self.chunk_size},) counts")
        self.sums = sums.copy()
        self.counts = np.rint(counts).astype(np.int64)

    def add(self, chunk: np.ndarray) -> None:
        """Adds a chunk (k, D) predicted at the current step."""
        chunk = np.asarray(chunk, dtype=np.float64)
        if chunk.ndim != 2 or chunk.shape[0] != self.chunk_size:
            raise ValueError(f"a chunk must be ({self.chunk_size}, D), got {chunk.shape}")
        if self.sums is None or self.sums.shape[1] != chunk.shape[1]:
            if self.counts.any():
                raise ValueError(f"a chunk of {chunk.shape[1]} dimensions among chunks of {self.sums.shape[1]}")
            self.sums = np.zeros_like(chunk)
        self.sums += self._weights[self.counts][:, None] * chunk
        self.counts += 1

    def peek(self, offset: int = 0) -> np.ndarray | None:
        """The ensembled action ``offset`` steps ahead from what is known now, or None if no chunk covers it."""
        if self.sums is None or not 0 <= offset < self.chunk_size or self.counts[offset] == 0:
            return None
        return self.sums[offset] / self._totals[self.counts[offset]]

    def step(self, chunk: np.ndarray | None = None) -> np.ndarray:
        """Adds this step's chunk (k, D) if any; returns the ensembled action (D,) for this step and
        moves on to the next step."""
        if chunk is not None:
            self.add(chunk)
        action = self.peek(0)
        if action is None:
            raise RuntimeError("no chunk covers this step: pass a chunk to the first step() and at least every k steps")
        self.sums = np.roll(self.sums, -1, axis=0)
        self.sums[-1] = 0.0
        self.counts = np.roll(self.counts, -1)
        self.counts[-1] = 0
        return action
