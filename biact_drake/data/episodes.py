"""Episode files: one HDF5 file per demonstration, the ALOHA/ACT layout extended for bilateral data.

Layout (schema version 1, DESIGN.md "Episode files"), all written at ``record_rate_hz``::

    /observations/qpos     (T, 5)  follower θ, rad
    /observations/qvel     (T, 5)  follower ω, rad/s
    /observations/effort   (T, 5)  follower τ (RFOB estimate), N·m
    /observations/images/<camera>  (T, H, W, 3) uint8 RGB, cameras "gripper" and "overhead"
    /action                (T, 15) the leader's [θ, ω, τ]: what the policy learns to output
    /leader/qpos, /leader/qvel, /leader/effort  (T, 5) the leader's own signals
    /sim/plant_positions   (T, nq) optional: the simulator's generalized positions, for replay
    /sim/contact_torque    (T, 5)  optional: the simulator's contact torque on the follower (motor
                                   side, N·m), the truth the force channel estimates

    attributes: schema_version (int), task, object, seed, control_rate_hz, record_rate_hz,
                success_<stage> (bool, one per task stage); recorded episodes also carry
                force_filter_cutoff_hz and the YAML of their station_config and camera_config

Optional datasets and attributes may be absent; a reader that does not know one ignores it.

Joint order is :data:`biact_drake.config.JOINT_NAMES`. A file is written under a temporary name and
renamed when complete (:func:`write_episode`), so a file that ends in ``.hdf5`` is whole; the
reader still checks every file (:func:`open_episode`) and raises :class:`EpisodeFormatError` for a
foreign, truncated or wrong-version one. This module is deliberately small: the recorder builds on
it.
"""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

import h5py
import numpy as np
import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from biact_drake.core.atomic import atomic_path
from biact_drake.core.config import ARM_STATE_SIZE, CAMERA_NAMES, NUM_JOINTS
from biact_drake.core.errors import UserError
from biact_drake.station.config import CameraConfig, StationConfig

SCHEMA_VERSION = 1
# The ``object`` attribute of an episode without one (e.g. a teleoperation recording).
NO_OBJECT = "none"
EPISODE_SUFFIX = ".hdf5"
# Suffix of a file still being written; it never matches ``*.hdf5``.

REQUIRED_ATTRS = ("schema_version", "task", "object", "seed", "control_rate_hz", "record_rate_hz")
_ARM_KEYS = ("qpos", "qvel", "effort")
PLANT_POSITIONS = "sim/plant_positions"
CONTACT_TORQUE = "sim/contact_torque"
# The ``object_color`` attribute of an episode whose object has its own colour in the images
# (otherwise the R, G, B it was painted).
OWN_COLOR = "own"
# What an optional attribute means in an episode recorded before the attribute existed.
ATTRIBUTE_DEFAULTS = {
    "grasp_opening": "fitted",
    "object_color": OWN_COLOR,
    "stand_offset": [0.0, 0.0],
    # A recorded trial's scene perturbations: a nudge's sliding stand and the distractors.
    "nudge_mm": 0.0,
    "distractors": 0,
    # rad/s: a demonstrator's gentle touch (grip_by_feel's ``collect --touch-rate``; 0: none).
    "touch_rate": 0.0,
}
# Config attributes compared as configs: attribute -> (schema, fields not compared). Meshcat's
# view changes nothing recorded.
_COMPARED_AS_CONFIGS = {
    "station_config": (StationConfig, ("view_position", "view_target")),
    "camera_config": (CameraConfig, ()),
}


def episode_stand_offset(attrs: dict) -> tuple[float, float]:
    """Where the episode's stand was moved (m, world x, y; (0, 0) in a file from before the stand moved)."""
    offset = np.asarray(plain_attribute(attrs.get("stand_offset", ATTRIBUTE_DEFAULTS["stand_offset"])), dtype=float)
    if offset.shape != (2,) or not np.all(np.isfinite(offset)):
        raise EpisodeFormatError(f"the episode's stand_offset must be two finite numbers, got {offset.tolist()}")
    return float(offset[0]), float(offset[1])


def episode_trial_perturbations(attrs: dict) -> tuple[float, int]:
    """A recorded trial's nudge (mm) and its number of distractors ((0, 0) in any other file)."""
    nudge = plain_attribute(attrs.get("nudge_mm", ATTRIBUTE_DEFAULTS["nudge_mm"]))
    count = plain_attribute(attrs.get("distractors", ATTRIBUTE_DEFAULTS["distractors"]))
    try:
        valid = np.isfinite(float(nudge)) and float(nudge) >= 0 and int(count) == float(count) >= 0
    except (TypeError, ValueError):
        valid = False
    if not valid:
        raise EpisodeFormatError(
            f"the episode's nudge_mm must be a non-negative number and its distractors a count, got {nudge!r}, {count!r}"
        )
    return float(nudge), int(count)


def plain_attribute(value):
    """An HDF5 attribute as a plain Python value: text for bytes, a scalar for a numpy scalar, a
    list for an array (so that comparing two attributes gives one bool, never an array)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value.item() if isinstance(value, np.generic) else value


def comparable_attribute(key: str, value):
    """``value`` of attribute ``key`` in the form two recordings are compared in.

    A recorded config YAML (``station_config``, ``camera_config``) is read as the current code
    reads it, defaults filled in: a field added after an episode was recorded takes its default,
    which keeps the old behaviour (e.g. ``controller.communication_delay: 0``), so it does not make
    that episode differ; the fields not compared take their defaults too. Text that no longer
    loads (a field removed or renamed, not YAML) stays as it is, and so differs. Other attributes
    are returned as they are.
    """
    if key not in _COMPARED_AS_CONFIGS or not isinstance(value, str) or not value.strip():
        return value
    schema, ignored = _COMPARED_AS_CONFIGS[key]
    try:
        config = yaml_load_typed(schema=schema, data=value)
    except (RuntimeError, yaml.YAMLError):  # an unknown field, a wrong type, or not YAML at all
        return value
    default = schema()
    config = dc.replace(config, **{name: getattr(default, name) for name in ignored})
    return yaml_dump_typed(config)


class EpisodeFormatError(UserError, ValueError):
    """A file is not a readable episode of this schema (foreign, truncated or another version)."""


@dc.dataclass
class Episode:
    """One demonstration in memory. Arrays are time-major; state vectors are [θ(5), ω(5), τ(5)]."""

    # (T, 15) follower state: /observations/qpos, qvel, effort side by side.
    follower: np.ndarray
    # (T, 15) the policy's target: /action.
    action: np.ndarray
    # (T, 15) the leader's own signals: /leader/qpos, qvel, effort side by side.
    leader: np.ndarray
    # camera name -> (T, H, W, 3) uint8; empty when read with images=False.
    images: dict[str, np.ndarray] = dc.field(default_factory=dict)
    # File attributes (schema_version, task, object, seed, rates, success_<stage>).
    attrs: dict = dc.field(default_factory=dict)
    # (T, nq) the simulator's generalized positions (/sim/plant_positions), or None if not recorded.
    plant_positions: np.ndarray | None = None
    # (T, 5) the simulator's contact torque on the follower (/sim/contact_torque), or None.
    contact_torque: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.action)

    @property
    def record_rate_hz(self) -> float:
        """Samples per second (the ``record_rate_hz`` attribute; 100 Hz, the recorder's rate, if absent)."""
        return float(self.attrs.get("record_rate_hz", 100.0))


def list_episodes(directory: str | Path) -> list[Path]:
    """The complete episode files in ``directory``, sorted by name (partial files are skipped)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"episode directory {directory} does not exist")
    return sorted(p for p in directory.glob(f"*{EPISODE_SUFFIX}") if p.is_file())


def open_episode(path: str | Path) -> h5py.File:
    """Opens an episode file read-only after checking its schema; the caller closes it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no episode file {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:  # h5py raises OSError for truncated and non-HDF5 files alike
        # HDF5 stores the file's end address up front, so a cut-off file fails here, at open.
        reason = "it is truncated (cut off while being written?)" if "truncated" in str(e) else "not an HDF5 file"
        raise EpisodeFormatError(f"{path} is not a readable HDF5 episode file: {reason} ({e})") from e
    try:
        check_episode(f, path)
    except OSError as e:  # metadata that the file's end should have held
        f.close()
        raise EpisodeFormatError(f"{path} is truncated or corrupt ({e})") from e
    except BaseException:
        f.close()
        raise
    return f


def check_episode(f: h5py.File, path: str | Path = "<episode>") -> int:
    """Checks version, attributes, keys and shapes of an open file; returns its length T."""
    if "schema_version" not in f.attrs:
        raise EpisodeFormatError(f"{path} has no schema_version attribute: not a biact-drake episode")
    version = int(f.attrs["schema_version"])
    if version != SCHEMA_VERSION:
        raise EpisodeFormatError(
            f"{path} has episode schema version {version}; this reader reads version {SCHEMA_VERSION}"
        )
    missing = [a for a in REQUIRED_ATTRS if a not in f.attrs]
    if missing:
        raise EpisodeFormatError(f"{path} lacks the attribute(s) {missing}")
    _check_self_contained(f, path)
    try:
        action = f["action"]
        arm = [f[f"{group}/{key}"] for group in ("observations", "leader") for key in _ARM_KEYS]
        images = f["observations/images"]
    except KeyError as e:
        raise EpisodeFormatError(f"{path} lacks a required dataset: {e}") from e
    length = action.shape[0]
    if action.shape != (length, ARM_STATE_SIZE):
        raise EpisodeFormatError(f"{path}: /action has shape {action.shape}, expected (T, {ARM_STATE_SIZE})")
    if length == 0:
        raise EpisodeFormatError(f"{path} holds no time steps")
    for d in arm:
        if d.shape != (length, NUM_JOINTS):
            raise EpisodeFormatError(f"{path}: {d.name} has shape {d.shape}, expected ({length}, {NUM_JOINTS})")
    for name in CAMERA_NAMES:
        if name not in images:
            raise EpisodeFormatError(f"{path} has no /observations/images/{name}")
        shape = images[name].shape
        if len(shape) != 4 or shape[0] != length or shape[3] != 3:
            raise EpisodeFormatError(
                f"{path}: /observations/images/{name} has shape {shape}, expected ({length}, H, W, 3)"
            )
    if PLANT_POSITIONS in f:
        shape = f[PLANT_POSITIONS].shape
        if len(shape) != 2 or shape[0] != length:
            raise EpisodeFormatError(f"{path}: /{PLANT_POSITIONS} has shape {shape}, expected ({length}, nq)")
    if CONTACT_TORQUE in f and f[CONTACT_TORQUE].shape != (length, NUM_JOINTS):
        raise EpisodeFormatError(
            f"{path}: /{CONTACT_TORQUE} has shape {f[CONTACT_TORQUE].shape}, expected ({length}, {NUM_JOINTS})"
        )
    return length


def _check_self_contained(f: h5py.File, path) -> None:
    """An episode's data lie in the file itself: an external or soft link, or a virtual dataset
    (which HDF5 would resolve by reading other files), is refused. The attributes are read as
    plain values (:func:`plain_attribute`) and configs only through the typed YAML loader, so
    nothing in a file is ever executed."""
    found = []

    def visit(name: str, link) -> None:
        if isinstance(link, h5py.ExternalLink | h5py.SoftLink):
            found.append(f"/{name} is a link to {getattr(link, 'filename', '')}{link.path}")
        elif isinstance(link, h5py.HardLink) and isinstance(f[name], h5py.Dataset) and f[name].is_virtual:
            found.append(f"/{name} is a virtual dataset (its data lie in other files)")

    f.visititems_links(visit)
    if found:
        raise EpisodeFormatError(f"{path} is not self-contained: {found[0]}; an episode holds its own data")


def _arm_state(f: h5py.File, group: str) -> np.ndarray:
    return np.concatenate([np.asarray(f[f"{group}/{key}"], dtype=np.float64) for key in _ARM_KEYS], axis=1)


def read_episode(path: str | Path, *, images: bool = True) -> Episode:
    """Reads a whole episode; ``images=False`` skips the camera streams (the low-dimensional part only)."""
    with open_episode(path) as f:
        try:
            return Episode(
                follower=_arm_state(f, "observations"),
                action=np.asarray(f["action"], dtype=np.float64),
                leader=_arm_state(f, "leader"),
                images={name: np.asarray(f[f"observations/images/{name}"]) for name in CAMERA_NAMES} if images else {},
                attrs={k: plain_attribute(v) for k, v in f.attrs.items()},
                plant_positions=np.asarray(f[PLANT_POSITIONS], dtype=np.float64) if PLANT_POSITIONS in f else None,
                contact_torque=np.asarray(f[CONTACT_TORQUE], dtype=np.float64) if CONTACT_TORQUE in f else None,
            )
        except OSError as e:  # a dataset whose chunks were cut off
            raise EpisodeFormatError(f"{path} is truncated or corrupt ({e})") from e


# gzip level of the image datasets. Rendered frames are mostly flat colour: level 1 makes a
# 6 s episode at 180×320 7.7 MB instead of 208 MB (raw, 9 s at 360×640 would be ≈ 1.2 GB) and
# costs ≈ 0.25 ms more per frame read. Any HDF5 reader decodes gzip.
IMAGE_COMPRESSION = 1


def write_episode(path: str | Path, episode: Episode, *, image_compression: int | None = IMAGE_COMPRESSION) -> Path:
    """Writes ``episode`` to ``path`` atomically: a temporary name first, renamed when complete.

    ``image_compression`` is the gzip level (0-9) of the camera streams; None stores them raw.
    """
    path = Path(path)
    length = len(episode)
    for name, array in (("follower", episode.follower), ("action", episode.action), ("leader", episode.leader)):
        if array.shape != (length, ARM_STATE_SIZE):
            raise ValueError(f"episode.{name} has shape {array.shape}, expected ({length}, {ARM_STATE_SIZE})")
    if set(episode.images) != set(CAMERA_NAMES):
        raise ValueError(f"episode.images needs exactly the cameras {CAMERA_NAMES}, got {sorted(episode.images)}")
    attrs = dict(episode.attrs)
    attrs.setdefault("schema_version", SCHEMA_VERSION)
    missing = [a for a in REQUIRED_ATTRS if a not in attrs]
    if missing:
        raise ValueError(f"episode.attrs lacks {missing}")
    positions = episode.plant_positions
    if positions is not None and (positions.ndim != 2 or positions.shape[0] != length):
        raise ValueError(f"episode.plant_positions has shape {positions.shape}, expected ({length}, nq)")
    contact = episode.contact_torque
    if contact is not None and np.shape(contact) != (length, NUM_JOINTS):
        raise ValueError(f"episode.contact_torque has shape {np.shape(contact)}, expected ({length}, {NUM_JOINTS})")
    with atomic_path(path) as partial, h5py.File(partial, "w") as f:
        for group, state in (("observations", episode.follower), ("leader", episode.leader)):
            for i, key in enumerate(_ARM_KEYS):
                f[f"{group}/{key}"] = state[:, i * NUM_JOINTS : (i + 1) * NUM_JOINTS]
        f["action"] = episode.action
        for name in CAMERA_NAMES:
            frames = np.asarray(episode.images[name])
            if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[0] != length or frames.shape[3] != 3:
                raise ValueError(
                    f"images[{name!r}] must be ({length}, H, W, 3) uint8, got {frames.shape} {frames.dtype}"
                )
            # One chunk per frame: a training sample reads single frames.
            f.create_dataset(
                f"observations/images/{name}",
                data=frames,
                chunks=(1, *frames.shape[1:]),
                compression=None if image_compression is None else "gzip",
                compression_opts=image_compression,
            )
        if positions is not None:
            f[PLANT_POSITIONS] = np.asarray(positions, dtype=np.float64)
        if contact is not None:
            f[CONTACT_TORQUE] = np.asarray(contact, dtype=np.float64)
        for key, value in attrs.items():
            f.attrs[key] = value
    return path
