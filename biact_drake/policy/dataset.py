"""Training samples from episode files: (follower state at t, camera images at t, leader chunk t..t+k-1).

Every time step of every episode is one sample (index = episode offset + t), so drawing indices at
random gives each sample a random start. Where the chunk runs past the episode's end the last
action is repeated and ``is_pad`` marks those steps, which the loss and the CVAE encoder ignore.
The low-dimensional arrays are held in memory; frames are read from the files one at a time and
resized to the config's image size with OpenCV.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from pathlib import Path

import cv2
import h5py
import numpy as np
import torch

from biact_drake.config import NUM_JOINTS
from biact_drake.episodes import read_episode
from biact_drake.errors import UserError
from biact_drake.policy.config import PolicyConfig
from biact_drake.policy.normalization import NormStats


def resize_image(frame: np.ndarray, height: int, width: int) -> np.ndarray:
    """An (h, w, 3) uint8 RGB frame resized to (height, width, 3) (area filter when shrinking)."""
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {frame.shape} {frame.dtype}")
    if frame.shape[:2] == (height, width):
        return frame
    shrink = frame.shape[0] > height or frame.shape[1] > width
    return cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def images_to_tensor(frames: Sequence[np.ndarray], config: PolicyConfig) -> torch.Tensor:
    """Camera frames (config.cameras order) -> (N_cam, 3, H, W) uint8, resized to the config's size."""
    resized = [resize_image(f, config.image_height, config.image_width) for f in frames]
    return torch.from_numpy(np.stack(resized)).permute(0, 3, 1, 2).contiguous()


def split_episodes(paths: Sequence[Path], val_fraction: float, seed: int) -> tuple[list[Path], list[Path]]:
    """A seeded split by episode: (train, val). At least one validation episode when there are two or more."""
    paths = sorted(Path(p) for p in paths)
    order = list(range(len(paths)))
    random.Random(seed).shuffle(order)
    n_val = round(val_fraction * len(paths))
    if val_fraction > 0 and len(paths) >= 2:
        n_val = max(1, n_val)
    n_val = min(n_val, len(paths) - 1)
    val = sorted(paths[i] for i in order[:n_val])
    train = sorted(paths[i] for i in order[n_val:])
    return train, val


class MixedEpisodesError(UserError, ValueError):
    """The episodes of a training run do not come from one task and one recording set-up."""


# Episode attributes that must agree across a training set (None where an episode lacks one).
UNIFORM_ATTRS = ("task", "record_rate_hz", "force_filter_cutoff_hz", "camera_config", "station_config")


def describe_episodes(paths: Sequence[str | Path]) -> dict:
    """What a set of episode files holds, checked to be one task recorded one way.

    Returns the task, the sorted objects, each episode's (name, object, seed, the scripted
    operator's grasp opening, the object's colour in the images), the image size per
    camera and the common attributes of :data:`UNIFORM_ATTRS`: what a checkpoint records of its
    training data, so that a policy is evaluated on the task, cameras and signals it learned from.
    Raises :class:`MixedEpisodesError` naming the first file that differs (another task, image
    size, camera or station config, record rate or force filter).
    """
    from biact_drake.episodes import (
        ATTRIBUTE_DEFAULTS,
        CAMERA_NAMES,
        comparable_attribute,
        open_episode,
        plain_attribute,
    )

    if not paths:
        raise ValueError("no episodes to describe")
    reference, first = None, None
    episodes = []
    for path in paths:
        path = Path(path)
        with open_episode(path) as f:
            attrs = {key: plain_attribute(f.attrs.get(key)) for key in UNIFORM_ATTRS}
            attrs["image_size"] = {name: list(f[f"observations/images/{name}"].shape[1:3]) for name in CAMERA_NAMES}
            optional = {key: plain_attribute(f.attrs.get(key, default)) for key, default in ATTRIBUTE_DEFAULTS.items()}
            episodes.append(
                {
                    "name": path.name,
                    "object": str(f.attrs["object"]),
                    "seed": int(f.attrs["seed"]),
                    "grasp_opening": optional["grasp_opening"],
                    "object_color": optional["object_color"],
                }
            )
        if reference is None:
            reference, first = attrs, path.name
            compared = {key: comparable_attribute(key, value) for key, value in attrs.items()}
            continue
        for key, value in attrs.items():
            # Configs as the current code reads them: a field added since takes its default.
            if comparable_attribute(key, value) != compared[key]:
                shown = {
                    k: (str(v)[:60] + "…" if len(str(v)) > 60 else v)
                    for k, v in ((first, reference[key]), (path.name, value))
                }
                raise MixedEpisodesError(
                    f"the episodes mix {key}: {first} has {shown[first]!r}, {path.name} has {shown[path.name]!r}; "
                    "train on episodes of one task recorded one way (one collection per folder)"
                )
    return {
        **reference,
        "objects": sorted({e["object"] for e in episodes}),
        "episodes": episodes,
    }


class EpisodeDataset(torch.utils.data.Dataset):
    """Samples from episode files; normalised with ``stats`` (computed from these episodes if None).

    An item is a dict of tensors: ``state`` (D,) and ``actions`` (k, D) float32, normalised;
    ``images`` (N_cam, 3, H, W) uint8; ``is_pad`` (k,) bool; ``done`` (k,) float32, 1 where step
    t + i lies in the episode's last ``config.done_seconds`` or past its end (the done head's labels).
    """

    def __init__(self, paths: Sequence[str | Path], config: PolicyConfig, stats: NormStats | None = None):
        if not paths:
            raise ValueError("an EpisodeDataset needs at least one episode file")
        self.paths = [Path(p) for p in paths]
        self.config = config
        d = config.state_dim
        episodes = [read_episode(p, images=False) for p in self.paths]  # checks each file's schema
        self._states = [e.follower[:, :d] for e in episodes]
        self._actions = [e.action[:, :d] for e in episodes]
        self.stats = stats if stats is not None else NormStats.compute(self._states, self._actions, config.std_floor)
        if self.stats.dim != d:
            raise ValueError(f"normalisation statistics are {self.stats.dim}-d but the config's state is {d}-d")
        self._states = [self.stats.normalize_state(s).astype(np.float32) for s in self._states]
        self._actions = [self.stats.normalize_action(a).astype(np.float32) for a in self._actions]
        self.lengths = np.array([len(a) for a in self._actions])
        # The first step of each episode that is labelled done (its own record rate).
        self._done_from = [
            length - round(config.done_seconds * e.record_rate_hz)
            for length, e in zip(self.lengths, episodes, strict=True)
        ]
        self._offsets = np.concatenate([[0], np.cumsum(self.lengths)])
        self._files: dict[int, h5py.File] = {}

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """Sample index -> (episode number, time step)."""
        if not 0 <= index < len(self):
            raise IndexError(f"sample {index} is outside 0..{len(self) - 1}")
        episode = int(np.searchsorted(self._offsets, index, side="right") - 1)
        return episode, int(index - self._offsets[episode])

    def _file(self, episode: int) -> h5py.File:
        if episode not in self._files:
            self._files[episode] = h5py.File(self.paths[episode], "r")
        return self._files[episode]

    def frames(self, episode: int, t: int) -> list[np.ndarray]:
        f = self._file(episode)
        return [f[f"observations/images/{camera}"][t] for camera in self.config.cameras]

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        episode, t = self.locate(int(index))
        k = self.config.chunk_size
        actions = self._actions[episode]
        chunk = actions[t : t + k]
        valid = len(chunk)
        if valid < k:
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], k - valid, axis=0)])
        is_pad = np.arange(k) >= valid
        done = t + np.arange(k) >= self._done_from[episode]
        return {
            "state": torch.from_numpy(self._states[episode][t]),
            "images": images_to_tensor(self.frames(episode, t), self.config),
            "actions": torch.from_numpy(np.ascontiguousarray(chunk)),
            "is_pad": torch.from_numpy(is_pad),
            "done": torch.from_numpy(done.astype(np.float32)),
        }

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()

    def __getstate__(self):  # open HDF5 handles do not cross process boundaries
        state = self.__dict__.copy()
        state["_files"] = {}
        return state


def stack_samples(items: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stacks samples into a batch, on the CPU (a data loader's collate function; images stay uint8)."""
    return {key: torch.stack([item[key] for item in items]) for key in items[0]}


def to_device(batch: dict[str, torch.Tensor], device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """A stacked batch on ``device``, images as float in [0, 1]."""
    batch = {key: value.to(device) for key, value in batch.items()}
    batch["images"] = batch["images"].float().div_(255.0)
    return batch


def collate(items: Sequence[dict[str, torch.Tensor]], device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """Stacks samples into a batch on ``device``; images become float in [0, 1]."""
    return to_device(stack_samples(items), device)


def augment_images(images: torch.Tensor, config: PolicyConfig, generator: torch.Generator) -> torch.Tensor:
    """Random shift (replicate-padded crop), brightness, colour, hue and saturation jitter per image:
    (B, N, 3, H, W) in [0, 1]."""
    jitters = (config.augment_brightness, config.augment_color, config.augment_hue, config.augment_saturation)
    if config.augment_shift == 0 and not any(jitters):
        return images
    batch, cameras, _, height, width = images.shape
    flat = images.flatten(0, 1)
    if config.augment_shift > 0:
        py, px = round(config.augment_shift * height), round(config.augment_shift * width)
        padded = torch.nn.functional.pad(flat, (px, px, py, py), mode="replicate")
        dy = torch.randint(0, 2 * py + 1, (len(flat),), generator=generator).tolist()
        dx = torch.randint(0, 2 * px + 1, (len(flat),), generator=generator).tolist()
        flat = torch.stack(
            [padded[i, :, y : y + height, x : x + width] for i, (y, x) in enumerate(zip(dy, dx, strict=True))]
        )
    if config.augment_brightness > 0:
        b = config.augment_brightness
        scale = 1 + (torch.rand(len(flat), generator=generator) * 2 - 1) * b
        flat = (flat * scale.to(flat.device)[:, None, None, None]).clamp_(0, 1)
    if config.augment_color > 0:  # drawn after the others, so runs without it draw as before
        c = config.augment_color
        gains = 1 + (torch.rand(len(flat), 3, generator=generator) * 2 - 1) * c
        flat = (flat * gains.to(flat.device)[:, :, None, None]).clamp_(0, 1)
    if config.augment_hue > 0 or config.augment_saturation > 0:  # drawn last, for the same reason
        angles = (torch.rand(len(flat), generator=generator) * 2 - 1) * config.augment_hue * torch.pi
        saturations = 1 - torch.rand(len(flat), generator=generator) * config.augment_saturation
        mixing = hue_saturation_matrices(angles, saturations).to(flat.device)
        flat = torch.einsum("nij,njhw->nihw", mixing, flat).clamp_(0, 1)
    return flat.view(batch, cameras, 3, height, width)


def hue_saturation_matrices(angles: torch.Tensor, saturations: torch.Tensor) -> torch.Tensor:
    """(N, 3, 3) RGB maps that turn colours by ``angles`` (rad) about the grey axis (1, 1, 1) and
    scale their distance from it by ``saturations``: grey stays grey, brightness (the channels'
    mean) is kept, a turn of 2π/3 takes red to green."""
    axis = torch.full((3,), 3**-0.5)
    grey = torch.outer(axis, axis)  # projection onto the grey axis
    cross = torch.tensor([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]]) * 3**-0.5  # [axis]×
    cos, sin = angles.cos()[:, None, None], angles.sin()[:, None, None]
    rotation = cos * torch.eye(3) + sin * cross + (1 - cos) * grey  # Rodrigues' formula
    return grey + saturations[:, None, None] * (rotation - grey)


def augment_state(state: torch.Tensor, config: PolicyConfig, generator: torch.Generator) -> torch.Tensor:
    """Normalised states (B, D) with Gaussian noise of ``augment_state_noise`` on θ, ω and of
    ``augment_force_noise`` on τ (Bi-ACT's force input); unchanged, with no random draw, when no
    noise falls on this state (both 0, or only force noise on a w/o-force state)."""
    scale = torch.full((state.shape[-1],), config.augment_state_noise)
    scale[2 * NUM_JOINTS :] = config.augment_force_noise  # nothing there for a w/o-force state
    if not scale.any():  # no random draw either, so the run is the one without augmentation
        return state
    noise = torch.randn(state.shape, generator=generator) * scale
    return state + noise.to(state.device)
