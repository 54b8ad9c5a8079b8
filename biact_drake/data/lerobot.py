"""LeRobot datasets, both ways: episode files → a LeRobot v3.0 dataset, and back.

The layout follows LeRobot's own code field for field: LeRobot 0.6.2 (commit 7427f31,
``codebase_version`` "v3.0"; ``src/lerobot/datasets/``: dataset_metadata.py, dataset_writer.py,
io_utils.py, compute_stats.py, video_utils.py)::

    OUT/meta/info.json                              fps, robot_type, features (dtype, shape, names), paths
    OUT/meta/stats.json                             min, max, mean, std, count, q01 … q99 per feature
    OUT/meta/tasks.parquet                          task_index, task (the pandas index)
    OUT/meta/episodes/chunk-000/file-000.parquet    one row per episode: lengths, data and video
                                                    positions, per-episode stats, biact-drake's own
                                                    attributes (``biact_drake/...``)
    OUT/data/chunk-000/file-000.parquet             one row per frame
    OUT/videos/observation.images.<camera>/chunk-000/file-NNN.mp4

The features: ``observation.state`` (15, the follower's [θ, ω̂, τ̂] per joint), ``action`` (15, the
leader command [θ, ω, τ]), ``observation.images.gripper`` and ``observation.images.overhead``
(video), and the bilateral fields no LeRobot robot records: ``leader.state`` (15, the leader's
own [θ, ω̂, τ̂]) and, where every episode has it, ``follower.contact_torque`` (5, the simulator's
contact torque on the follower). Their names do not start with ``observation.``, so LeRobot's
policies do not take them as inputs.

Videos: H.264 in yuv444p at CRF 12 by default (``h264``; PSNR ≥ 35 dB on every frame of the
96×128 renders, where 4:2:0 chroma falls below that on their sharp colour edges), or AV1
(``av1``: SVT-AV1, 4:2:0, CRF 20, LeRobot's default codec). Frame k of an episode sits at
``from_timestamp + k / fps`` in its camera's file, one continuous stream per file; a file is
started anew past :data:`MAX_VIDEO_SECONDS` (LeRobot compares timestamps in float32, which loses
its 0.1 ms tolerance in files over about 1000 s).

Nothing here imports torch (pyarrow and PyAV: ``pip install -e '.[lerobot]'``). The dataset is
written under a temporary name beside ``OUT`` and renamed when complete, so a killed export leaves
no half dataset at ``OUT``; a rerun starts over, and an ``OUT`` that exists is refused.

Back: :func:`biact_drake.data.lerobot_import.import_lerobot` reads a v3.0 dataset with these
features into episode files, which ``biact-drake train`` then trains on as on any recording
(``train --data lerobot:DIR``).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from biact_drake.core.config import ARM_STATE_SIZE, CAMERA_NAMES, JOINT_NAMES, NUM_JOINTS
from biact_drake.core.errors import UserError
from biact_drake.data.describe import describe_episodes
from biact_drake.data.episodes import (
    EPISODE_SUFFIX,
    NO_OBJECT,
    Episode,
    list_episodes,
    read_episode,
)

CODEBASE_VERSION = "v3.0"
LEROBOT_LAYOUT = "LeRobot 0.6.2 (commit 7427f31), codebase_version v3.0"
ROBOT_TYPE = "openmanipulator_x_bilateral"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB, VIDEO_FILES_SIZE_IN_MB = 100, 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
MAX_VIDEO_SECONDS = 600.0
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
CODECS = {
    # name: (PyAV encoder, pixel format, options)
    "h264": ("libx264", "yuv444p", {"crf": "12", "g": "2", "preset": "fast"}),
    "av1": ("libsvtav1", "yuv420p", {"crf": "20", "g": "2", "preset": "8"}),
}
STATE_NAMES = [f"{kind}_{joint}" for kind in ("theta", "omega", "tau") for joint in JOINT_NAMES]
PREFIX = "biact_drake/"  # the episodes table's columns of biact-drake's own attributes
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


class LeRobotError(UserError, ValueError):
    """A dataset cannot be exported or read as asked (no episodes, mixed tasks, a foreign file)."""


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise LeRobotError("LeRobot datasets need pyarrow and av: pip install -e '.[lerobot]'") from None
    return pa, pq


def _av():
    try:
        import av
    except ImportError:
        raise LeRobotError("LeRobot datasets need pyarrow and av: pip install -e '.[lerobot]'") from None
    return av


def video_key(camera: str) -> str:
    return f"observation.images.{camera}"


def task_text(task: str, object_name: str) -> str:
    """The task's words, as LeRobot's language-conditioned tools read them."""
    if task == "pick_place":
        return f"pick the {object_name.replace('_', ' ')} and place it in the circle"
    if task == "drawer":
        return f"open the drawer, put the {object_name.replace('_', ' ')} in it and close it"
    if task == "grip_by_feel":  # the same words for every ball: the name would tell its core
        return "pick the ball and place it in the circle without crushing it"
    if object_name in ("", NO_OBJECT):
        return task.replace("_", " ")
    return f"{task.replace('_', ' ')} with the {object_name.replace('_', ' ')}"


# --- export ----------------------------------------------------------------------------------


def export_lerobot(
    episode_dir: str | Path,
    out: str | Path,
    *,
    repo_id: str | None = None,
    task: str | None = None,
    codec: str = "h264",
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Writes the episode files of ``episode_dir`` as a LeRobot v3.0 dataset at ``out``; returns a
    summary (episodes, frames, tasks, features, files). ``task`` replaces every episode's task text
    (default: its task and object, :func:`task_text`); ``progress(name)`` is called per episode."""
    out = Path(out)
    paths, described = check_export(episode_dir, out, codec)
    partial = out.with_name(f".{out.name}.partial")
    if partial.exists():  # a cut-off export: start over
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    try:
        summary = _write_dataset(paths, described, partial, repo_id, task, codec, progress)
        os.replace(partial, out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    summary["out"] = str(out)
    return summary


def check_export(episode_dir: str | Path, out: str | Path, codec: str = "h264") -> tuple[list[Path], dict]:
    """What :func:`export_lerobot` checks before it writes anything: the codec, a free ``out``, and
    episode files of one task recorded one way. Returns their paths and description."""
    if codec not in CODECS:
        raise LeRobotError(f"--codec must be one of {', '.join(CODECS)}, got {codec!r}")
    if Path(out).exists():
        raise LeRobotError(f"{out} exists: export into a new directory (or delete it)")
    try:
        paths = list_episodes(episode_dir)
    except FileNotFoundError as error:
        raise LeRobotError(str(error)) from None
    if not paths:
        raise LeRobotError(f"no episode files (*{EPISODE_SUFFIX}) in {episode_dir}")
    return paths, describe_episodes(paths)  # one task, recorded one way, or a one-line error


class _VideoFiles:
    """One camera's videos: episodes appended to one continuous stream per file."""

    def __init__(self, root: Path, camera: str, codec: str, fps: int, size: tuple[int, int]):
        self.root, self.key, self.codec, self.fps, self.size = root, video_key(camera), codec, fps, size
        self.file_index, self.frames_in_file, self.container, self.stream = -1, 0, None, None

    def _open(self) -> None:
        av = _av()
        self.close()
        self.file_index += 1
        path = self.root / VIDEO_PATH.format(video_key=self.key, chunk_index=0, file_index=self.file_index)
        path.parent.mkdir(parents=True, exist_ok=True)
        encoder, pixels, options = CODECS[self.codec]
        with open(os.devnull, "w") as devnull, contextlib.redirect_stderr(devnull):
            self.container = av.open(str(path), "w")
            self.stream = self.container.add_stream(encoder, rate=self.fps, options=options)
        self.stream.pix_fmt, self.stream.height, self.stream.width = pixels, *self.size
        self.frames_in_file = 0

    def add(self, frames: np.ndarray) -> dict:
        """Appends an episode's frames (T, H, W, 3); returns its episodes-table columns."""
        av = _av()
        if self.container is None or (self.frames_in_file + len(frames)) / self.fps > MAX_VIDEO_SECONDS:
            self._open()
        start = self.frames_in_file
        for frame in frames:
            for packet in self.stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")):
                self.container.mux(packet)
        self.frames_in_file += len(frames)
        return {
            f"videos/{self.key}/chunk_index": 0,
            f"videos/{self.key}/file_index": self.file_index,
            f"videos/{self.key}/from_timestamp": start / self.fps,
            f"videos/{self.key}/to_timestamp": self.frames_in_file / self.fps,
        }

    def close(self) -> None:
        if self.container is not None:
            for packet in self.stream.encode():
                self.container.mux(packet)
            self.container.close()
            self.container = None


def _stats(values: np.ndarray) -> dict:
    """LeRobot's per-feature statistics of (N, D) values (compute_stats.py: population std)."""
    values = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    stats = {
        "min": values.min(0),
        "max": values.max(0),
        "mean": values.mean(0),
        "std": values.std(0),
        "count": np.array([len(values)]),
    }
    for q in QUANTILES:
        stats[f"q{round(q * 100):02d}"] = np.quantile(values, q, axis=0)
    return stats


def _image_stats(frames: np.ndarray) -> dict:
    """Per-channel statistics of sampled frames in [0, 1], shaped (3, 1, 1) as LeRobot's."""
    count = len(frames)
    n = max(min(100, count), min(int(count**0.75), 10000))
    picked = frames[np.round(np.linspace(0, count - 1, n)).astype(int)].astype(np.float64) / 255.0
    pixels = picked.reshape(-1, 3)
    stats = {key: value.reshape(3, 1, 1) for key, value in _stats(pixels).items() if key != "count"}
    stats["count"] = np.array([n])
    return stats


def _pooled(stats: list[dict]) -> dict:
    """Episode statistics pooled as LeRobot's aggregate_feature_stats does (quantiles enveloped)."""
    counts = np.array([s["count"][0] for s in stats], dtype=np.float64)
    weights = (counts / counts.sum()).reshape(-1, *([1] * np.ndim(stats[0]["mean"])))
    means = np.stack([s["mean"] for s in stats])
    mean = (weights * means).sum(0)
    variance = (weights * (np.stack([s["std"] for s in stats]) ** 2 + (means - mean) ** 2)).sum(0)
    pooled = {
        "min": np.min([s["min"] for s in stats], axis=0),
        "max": np.max([s["max"] for s in stats], axis=0),
        "mean": mean,
        "std": np.sqrt(variance),
        "count": np.array([int(counts.sum())]),
    }
    for q in QUANTILES:
        key = f"q{round(q * 100):02d}"
        values = np.stack([s[key] for s in stats])
        pooled[key] = values.min(0) if q <= 0.5 else values.max(0)
    return pooled


def _features(shape: dict[str, list[int]], contact: bool) -> dict:
    vector = {"dtype": "float32", "shape": [ARM_STATE_SIZE], "names": STATE_NAMES}
    features = {"observation.state": vector, "action": dict(vector), "leader.state": dict(vector)}
    if contact:
        features["follower.contact_torque"] = {"dtype": "float32", "shape": [NUM_JOINTS], "names": list(JOINT_NAMES)}
    for camera in CAMERA_NAMES:
        features[video_key(camera)] = {
            "dtype": "video",
            "shape": [*shape[camera], 3],
            "names": ["height", "width", "channels"],
        }
    return {**features, **DEFAULT_FEATURES}


def _video_info(codec: str, fps: int, height: int, width: int) -> dict:
    encoder, pixels, options = CODECS[codec]
    return {
        "video.height": height,
        "video.width": width,
        "video.codec": "h264" if codec == "h264" else "av1",
        "video.pix_fmt": pixels,
        "video.fps": fps,
        "video.channels": 3,
        "has_audio": False,
        "video.g": int(options["g"]),
        "video.crf": int(options["crf"]),
        "video.preset": options["preset"] if codec == "h264" else int(options["preset"]),
        "video.fast_decode": 0,
        "video.video_backend": "pyav",
        "video.extra_options": {},
        "is_depth_map": False,
    }


def _write_dataset(paths, described, root: Path, repo_id, task_override, codec, progress) -> dict:
    pa, pq = _pyarrow()
    first = read_episode(paths[0], images=False)
    fps = round(first.record_rate_hz)
    if abs(first.record_rate_hz - fps) > 1e-9:
        raise LeRobotError(
            f"LeRobot datasets have a whole number of frames per second; these record {first.record_rate_hz}"
        )
    shape = {camera: described["image_size"][camera] for camera in CAMERA_NAMES}
    contact = all(read_episode(p, images=False).contact_torque is not None for p in paths)
    features = _features(shape, contact)
    vectors = [name for name, f in features.items() if f["dtype"] == "float32" and f["shape"] != [1]]
    videos = {camera: _VideoFiles(root, camera, codec, fps, tuple(shape[camera])) for camera in CAMERA_NAMES}
    tasks: dict[str, int] = {}
    columns: dict[str, list] = {name: [] for name in features if features[name]["dtype"] != "video"}
    episodes, episode_stats = [], []
    total = 0
    try:
        for k, path in enumerate(paths):
            episode = read_episode(path)
            text = task_override or task_text(str(episode.attrs["task"]), str(episode.attrs.get("object", NO_OBJECT)))
            task_index = tasks.setdefault(text, len(tasks))
            n = len(episode)
            values = {
                "observation.state": episode.follower,
                "action": episode.action,
                "leader.state": episode.leader,
            }
            if contact:
                values["follower.contact_torque"] = episode.contact_torque
            frame_index = np.arange(n)
            values["timestamp"] = (frame_index / fps).astype(np.float32)
            values["frame_index"] = frame_index
            values["episode_index"] = np.full(n, k)
            values["index"] = total + frame_index
            values["task_index"] = np.full(n, task_index)
            for name in columns:
                columns[name].append(np.asarray(values[name], dtype=np.float32 if name in vectors else None))
            row = {"episode_index": k, "tasks": [text], "length": n, "data/chunk_index": 0, "data/file_index": 0}
            row |= {"dataset_from_index": total, "dataset_to_index": total + n}
            stats = {name: _stats(values[name]) for name in columns}
            for camera in CAMERA_NAMES:
                row |= videos[camera].add(episode.images[camera])
                stats[video_key(camera)] = _image_stats(episode.images[camera])
            row |= {f"stats/{name}/{stat}": value.tolist() for name, s in stats.items() for stat, value in s.items()}
            row |= {"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
            row |= _biact_columns(episode, path.name)
            episodes.append(row)
            episode_stats.append(stats)
            total += n
            if progress:
                progress(path.name)
    finally:
        for files in videos.values():
            files.close()

    data = pa.table(
        {
            name: pa.array(list(np.concatenate(parts)), pa.list_(pa.float32(), features[name]["shape"][0]))
            if name in vectors
            else pa.array(np.concatenate(parts), pa.float32() if name == "timestamp" else pa.int64())
            for name, parts in columns.items()
        }
    )
    data = data.replace_schema_metadata({"huggingface": json.dumps({"info": {"features": _hf_features(features)}})})
    _write_parquet(pq, data, root / DATA_PATH.format(chunk_index=0, file_index=0))
    _write_parquet(pq, pa.Table.from_pylist(episodes), root / EPISODES_PATH)
    _write_tasks(pa, pq, tasks, root / "meta" / "tasks.parquet")
    pooled = {name: _pooled([s[name] for s in episode_stats]) for name in episode_stats[0]}
    _write_json(
        root / "meta" / "stats.json", {name: {k: v.tolist() for k, v in s.items()} for name, s in pooled.items()}
    )
    for camera in CAMERA_NAMES:
        features[video_key(camera)]["info"] = _video_info(codec, fps, *shape[camera])
    info = {
        "codebase_version": CODEBASE_VERSION,
        "fps": fps,
        "features": features,
        "total_episodes": len(episodes),
        "total_frames": total,
        "total_tasks": len(tasks),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "robot_type": ROBOT_TYPE,
        "splits": {"train": f"0:{len(episodes)}"},
    }
    _write_json(root / "meta" / "info.json", info)
    (root / "README.md").write_text(_card(repo_id, described, info))
    return {
        "episodes": len(episodes),
        "frames": total,
        "tasks": list(tasks),
        "fps": fps,
        "codec": codec,
        "features": list(features),
        "videos": {video_key(c): videos[c].file_index + 1 for c in CAMERA_NAMES},
        "layout": LEROBOT_LAYOUT,
    }


def _biact_columns(episode: Episode, name: str) -> dict:
    """The episode's biact-drake attributes as episodes-table columns (all of them, as JSON, too)."""
    attrs = episode.attrs
    row = {
        f"{PREFIX}file": name,
        f"{PREFIX}task": str(attrs["task"]),
        f"{PREFIX}object": str(attrs.get("object", NO_OBJECT)),
        f"{PREFIX}seed": int(attrs["seed"]),
    }
    row |= {f"{PREFIX}{key}": bool(value) for key, value in attrs.items() if key.startswith("success_")}
    row[f"{PREFIX}attrs"] = json.dumps(attrs, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v))
    return row


def _hf_features(features: dict) -> dict:
    """The ``huggingface`` schema metadata of the data table (datasets' feature types)."""
    hf = {}
    for name, feature in features.items():
        if feature["dtype"] == "video":
            continue
        value = {"dtype": feature["dtype"], "_type": "Value"}
        hf[name] = (
            value if feature["shape"] == [1] else {"feature": value, "length": feature["shape"][0], "_type": "List"}
        )
    return hf


def _write_parquet(pq, table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="snappy", use_dictionary=True)


def _write_tasks(pa, pq, tasks: dict[str, int], path: Path) -> None:
    """tasks.parquet as LeRobot writes it through pandas: the task string is the (named) index."""
    table = pa.table(
        {"task_index": pa.array(list(tasks.values()), pa.int64()), "task": pa.array(list(tasks), pa.string())}
    )
    pandas = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    _write_parquet(pq, table.replace_schema_metadata({"pandas": json.dumps(pandas)}), path)


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4, ensure_ascii=False) + "\n")


def _card(repo_id: str | None, described: dict, info: dict) -> str:
    """The dataset card (README.md) the Hub shows, in LeRobot's form."""
    return f"""---
tags: [LeRobot, biact-drake, bilateral-control]
task_categories: [robotics]
configs:
- config_name: default
  data_files: data/*/*.parquet
---

# {repo_id or "a biact-drake dataset"}

Bilateral teleoperation demonstrations of the `{described["task"]}` task ({", ".join(described["objects"])}),
recorded by biact-drake (a simulated Bi-ACT lab in Drake) and exported in the LeRobot v3.0 format:
{info["total_episodes"]} episodes, {info["total_frames"]} frames at {info["fps"]} Hz.

`observation.state` is the follower's [θ, ω, τ] per joint (rad, rad/s, N·m; τ the reaction-force
observer's estimate), `action` the leader's command [θ, ω, τ], `leader.state` the leader's own
[θ, ω, τ]; joints {", ".join(JOINT_NAMES)}.
"""
