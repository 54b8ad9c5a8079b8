"""The network uses each of its inputs: images, θ/ω, and τ (the force input, the point of Bi-ACT).

The tiny model trains once on eight episodes, a full factorial over three hidden values: a bar's
place in both cameras, the follower's θ/ω, and its τ, each at one of two levels. The leader's
first three joints copy the three values, one each, so each target is readable from one input
only and no input tells the others (every combination occurs). The model fits all three, so it
reads all three inputs; with one input zeroed at inference its own target misses by a clear
factor. A network (or data or inference path) that drops an input fails here.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from policy_support import IMAGE_SIZE, tiny_config

from biact_drake.core.config import CAMERA_NAMES, NUM_JOINTS
from biact_drake.data.episodes import Episode, write_episode
from biact_drake.data.synthetic import synthetic_episode
from biact_drake.policy.inference import ActPolicy
from biact_drake.policy.train import train

pytestmark = pytest.mark.usefixtures("torch_single_thread")

LENGTH, STEPS = 40, 150
SOURCES = ("images", "theta_omega", "tau")  # source k sets the leader's joint k
FITS, FAILS_BY = 0.2, 3.0  # normalised chunk error of a fit; the factor by which ablation misses
BAR = 8  # the bar's width in pixels


def _episodes(directory) -> list[Episode]:
    template = synthetic_episode(0, LENGTH, IMAGE_SIZE)  # the inputs every episode shares
    episodes = []
    for i, levels in enumerate(itertools.product((-1.0, 1.0), repeat=len(SOURCES))):
        bar, theta, tau = levels
        images = {name: frames.copy() for name, frames in template.images.items()}
        column = int((bar + 1) / 2 * (IMAGE_SIZE[1] - BAR))
        for frames in images.values():
            frames[:, :, column : column + BAR] = (255, 255, 255)
        follower = template.follower.copy()
        follower[:, :NUM_JOINTS] = theta
        follower[:, NUM_JOINTS : 2 * NUM_JOINTS] = -theta
        follower[:, 2 * NUM_JOINTS :] = 0.5 * tau
        action = np.zeros_like(template.action)
        action[:, : len(SOURCES)] = levels
        episode = Episode(follower, action, action.copy(), images, {**template.attrs, "seed": i})
        write_episode(directory / f"episode_{i:03d}.hdf5", episode)
        episodes.append(episode)
    return episodes


def _without(source: str | None, follower: np.ndarray, images: dict) -> tuple[np.ndarray, dict]:
    """The inputs with ``source`` zeroed (None: as they are)."""
    follower, images = follower.copy(), {name: frames.copy() for name, frames in images.items()}
    if source == "images":
        for frames in images.values():
            frames[:] = 0
    elif source == "theta_omega":
        follower[: 2 * NUM_JOINTS] = 0.0
    elif source == "tau":
        follower[2 * NUM_JOINTS :] = 0.0
    return follower, images


def _errors(policy: ActPolicy, episodes: list[Episode], ablate: str | None = None) -> np.ndarray:
    """(3,) mean normalised chunk error of the three targets' joints, with ``ablate`` zeroed."""
    errors = []
    for episode in episodes:
        for t in range(0, LENGTH - policy.chunk_size, 6):
            state, images = _without(ablate, episode.follower[t], {c: episode.images[c][t] for c in CAMERA_NAMES})
            chunk = policy.predict(state, images)[:, : len(SOURCES)]  # (k, 3)
            target = episode.action[t : t + policy.chunk_size, : len(SOURCES)]
            errors.append(np.mean(np.abs(chunk - target), axis=0) / policy.stats.action_std[: len(SOURCES)])
    return np.mean(errors, axis=0)


def _trained(directory, *, use_force: bool) -> tuple[ActPolicy, list[Episode]]:
    directory.mkdir()
    episodes = _episodes(directory)
    config = tiny_config(steps=STEPS, val_every=STEPS, use_force=use_force, augment_shift=0.0)
    result = train(directory, config, directory / "run", progress=False, log=lambda _: None, loader_workers=0)
    return ActPolicy.load(result.last), episodes


@pytest.fixture(scope="module")
def bi_act_fit(tmp_path_factory):
    """The full model trained on the factorial episodes, and its errors without ablation."""
    policy, episodes = _trained(tmp_path_factory.mktemp("inputs") / "bi_act", use_force=True)
    return policy, episodes, _errors(policy, episodes)


@pytest.mark.slow
@pytest.mark.parametrize("source", SOURCES)
def test_the_network_uses_each_input(bi_act_fit, source):
    policy, episodes, full = bi_act_fit
    k = SOURCES.index(source)
    assert full[k] < FITS, f"the full model does not fit a target read from {source}: {full[k]:.3f}"
    ablated = _errors(policy, episodes, ablate=source)[k]
    assert ablated > FAILS_BY * full[k], f"{source} zeroed still fits ({ablated:.3f} vs {full[k]:.3f})"


def test_the_w_o_force_variant_cannot_read_the_force_input(tmp_path):
    """The same data: the 10-d variant fits the targets it sees, never sees τ and cannot fit its
    target, and zeroing τ changes none of its chunks."""
    policy, episodes = _trained(tmp_path / "no_force", use_force=False)
    images_error, theta_error, tau_error = _errors(policy, episodes)
    assert images_error < FITS and theta_error < FITS, (images_error, theta_error)
    assert tau_error > 0.5
    np.testing.assert_array_equal(_errors(policy, episodes, ablate="tau"), [images_error, theta_error, tau_error])
