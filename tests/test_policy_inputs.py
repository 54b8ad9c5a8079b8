"""The network uses each of its inputs: images, θ/ω, and τ (the force input, the point of Bi-ACT).

Each test trains the tiny model on episodes whose target (the leader's θ, one value per episode)
is readable from one input only; every other input is the same in every episode. The full model
fits; with that one input zeroed in the data it cannot tell the episodes apart and misses by a
clear factor. A network (or data path) that drops an input fails its test.
"""

from __future__ import annotations

import numpy as np
import pytest
from policy_support import IMAGE_SIZE, tiny_config

from biact_drake.core.config import CAMERA_NAMES, NUM_JOINTS
from biact_drake.data.episodes import Episode, write_episode
from biact_drake.data.synthetic import synthetic_episode
from biact_drake.policy.inference import ActPolicy
from biact_drake.policy.train import train

pytestmark = pytest.mark.usefixtures("torch_single_thread")

EPISODES, LENGTH = 4, 40
FITS, FAILS_BY = 0.2, 3.0  # normalised chunk error of a fit; the factor by which ablation misses


def _episodes(directory, source: str, *, ablate: bool) -> list[Episode]:
    """Episodes whose leader θ is v_i (one value per episode), visible only through ``source``."""
    template = synthetic_episode(0, LENGTH, IMAGE_SIZE)  # the inputs every episode shares
    episodes = []
    for i, value in enumerate(np.linspace(-1.0, 1.0, EPISODES)):
        follower = template.follower.copy()
        images = {name: frames.copy() for name, frames in template.images.items()}
        if source == "images":  # a bar whose position encodes v in both cameras
            column = int((value + 1) / 2 * (IMAGE_SIZE[1] - 8))
            for frames in images.values():
                frames[:, :, column : column + 8] = (255, 255, 255)
                if ablate:
                    frames[:] = 0
        elif source == "theta_omega":
            follower[:, :NUM_JOINTS] = value
            follower[:, NUM_JOINTS : 2 * NUM_JOINTS] = -value
            if ablate:
                follower[:, : 2 * NUM_JOINTS] = 0.0
        elif source == "tau":
            follower[:, 2 * NUM_JOINTS :] = 0.5 * value
            if ablate:
                follower[:, 2 * NUM_JOINTS :] = 0.0
        action = np.zeros_like(template.action)
        action[:, :NUM_JOINTS] = value
        episode = Episode(follower, action, action.copy(), images, {**template.attrs, "seed": i})
        write_episode(directory / f"episode_{i:03d}.hdf5", episode)
        episodes.append(episode)
    return episodes


def _fit_error(tmp_path, source: str, *, ablate: bool, use_force: bool = True) -> float:
    directory = tmp_path / f"{source}_{'ablated' if ablate else 'full'}_{use_force}"
    directory.mkdir()
    episodes = _episodes(directory, source, ablate=ablate)
    config = tiny_config(steps=120, use_force=use_force, augment_shift=0.0)
    result = train(directory, config, directory / "run", progress=False, log=lambda _: None, loader_workers=0)
    policy = ActPolicy.load(result.last)
    errors = []
    for episode in episodes:
        for t in range(0, LENGTH - policy.chunk_size, 6):
            chunk = policy.predict(episode.follower[t], {c: episode.images[c][t] for c in CAMERA_NAMES})
            target = episode.action[t : t + policy.chunk_size, :NUM_JOINTS]
            errors.append(np.mean(np.abs(chunk[:, :NUM_JOINTS] - target)) / policy.stats.action_std[0])
    return float(np.mean(errors))


@pytest.mark.slow
@pytest.mark.parametrize("source", ["images", "theta_omega", "tau"])
def test_the_network_uses_each_input(tmp_path, source):
    full = _fit_error(tmp_path, source, ablate=False)
    ablated = _fit_error(tmp_path, source, ablate=True)
    assert full < FITS, f"the full model does not fit a target read from {source}: {full:.3f}"
    assert ablated > FAILS_BY * full, f"{source} zeroed still fits ({ablated:.3f} vs {full:.3f})"


def test_the_w_o_force_variant_cannot_read_the_force_input(tmp_path):
    """The same τ-only data: Bi-ACT fits it (above), the 10-d variant never sees τ and cannot."""
    assert _fit_error(tmp_path, "tau", ablate=False, use_force=False) > 0.5
