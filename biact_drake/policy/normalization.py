"""Per-dimension mean/std normalisation of the follower state and the leader actions.

The statistics are computed over the training episodes and travel inside the checkpoint
(:meth:`NormStats.to_dict`), never in a side file.
"""

from __future__ import annotations

import dataclasses as dc
from collections.abc import Sequence

import numpy as np


@dc.dataclass
class NormStats:
    """Mean and std (physical units, std already floored) of the policy's state in and action out."""

    state_mean: np.ndarray
    state_std: np.ndarray
    action_mean: np.ndarray
    action_std: np.ndarray

    def __post_init__(self):
        arrays = [np.asarray(getattr(self, f.name), dtype=np.float64) for f in dc.fields(self)]
        for f, a in zip(dc.fields(self), arrays, strict=True):
            setattr(self, f.name, a)
        dims = {a.shape for a in arrays}
        if len(dims) != 1 or arrays[0].ndim != 1:
            raise ValueError(f"normalisation statistics must be four vectors of one size, got shapes {sorted(dims)}")
        if np.any(self.state_std <= 0) or np.any(self.action_std <= 0) or not all(np.isfinite(a).all() for a in arrays):
            raise ValueError("normalisation statistics must be finite with std > 0")

    @property
    def dim(self) -> int:
        return len(self.state_mean)

    @classmethod
    def compute(cls, states: Sequence[np.ndarray], actions: Sequence[np.ndarray], std_floor: float) -> NormStats:
        """Statistics over all time steps of the given (T_i, D) arrays; std is at least ``std_floor``."""
        state = np.concatenate(states, axis=0)
        action = np.concatenate(actions, axis=0)
        return cls(
            state_mean=state.mean(0),
            state_std=np.maximum(state.std(0), std_floor),
            action_mean=action.mean(0),
            action_std=np.maximum(action.std(0), std_floor),
        )

    def normalize_state(self, state: np.ndarray) -> np.ndarray:
        return (state - self.state_mean) / self.state_std

    def normalize_action(self, action: np.ndarray) -> np.ndarray:
        return (action - self.action_mean) / self.action_std

    def unnormalize_action(self, action: np.ndarray) -> np.ndarray:
        return action * self.action_std + self.action_mean

    def to_dict(self) -> dict[str, list[float]]:
        """Plain lists: what a checkpoint stores (loadable with ``torch.load(weights_only=True)``)."""
        return {f.name: getattr(self, f.name).tolist() for f in dc.fields(self)}

    @classmethod
    def from_dict(cls, data: dict) -> NormStats:
        return cls(**{f.name: data[f.name] for f in dc.fields(cls)})
