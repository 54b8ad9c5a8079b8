"""Replaying a recorded episode: its motion in Meshcat and its two camera streams as one video.

The motion comes from ``/sim/plant_positions``: the episode's scene is rebuilt (from its ``task``
and ``object`` attributes through :func:`biact_drake.tasks.scene_for`, and its stored station
config), and the plant is posed sample by sample while Meshcat records an animation. Nothing is
simulated again.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.systems.framework import DiagramBuilder

from biact_drake.config import StationConfig, load_station_config
from biact_drake.episodes import CAMERA_NAMES, NO_OBJECT, Episode
from biact_drake.station import ARM_ROLES, FOLLOWER, AddStationPlant, SceneHook, frame_meshcat

# Left to right in the replay video.
VIDEO_CAMERAS = CAMERA_NAMES
NO_OBJECT_NAMES = ("", NO_OBJECT)


def episode_object(attrs: dict) -> str | None:
    """The episode's object name, or None for a task without one."""
    name = str(attrs.get("object", ""))
    return None if name.lower() in NO_OBJECT_NAMES else name


def scene_for_episode(attrs: dict) -> SceneHook | None:
    """The scene hook the episode was recorded in, from its ``task`` and ``object`` attributes."""
    from biact_drake.tasks import scene_for

    return scene_for(str(attrs["task"]), episode_object(attrs))


def station_config_for_episode(attrs: dict) -> StationConfig:
    """The station config stored in the episode (``station_config`` YAML), else the default one."""
    text = attrs.get("station_config")
    return load_station_config(data=text) if text else StationConfig()


def station_roles(attrs: dict) -> tuple[str, ...]:
    """The arms the episode's plant held: both in teleoperation, the follower alone when a policy drove it."""
    return (FOLLOWER,) if attrs.get("station_mode") == "autonomous" else ARM_ROLES


def replay_in_meshcat(episode: Episode, meshcat: Meshcat, *, prefix: str = "replay") -> None:
    """Poses the episode's scene at every recorded sample and leaves the animation in ``meshcat``.

    Afterwards ``meshcat.StaticHtml()`` is a self-contained page that plays the episode.
    """
    positions = episode.plant_positions
    if positions is None:
        raise ValueError("the episode has no /sim/plant_positions to replay (it was not recorded by the simulator)")
    config = station_config_for_episode(episode.attrs)
    builder = DiagramBuilder()
    plant, scene_graph, _ = AddStationPlant(
        builder, config, scene_for_episode(episode.attrs), station_roles(episode.attrs)
    )
    if positions.shape[1] != plant.num_positions():
        raise ValueError(
            f"the episode records {positions.shape[1]} plant positions but its rebuilt scene has "
            f"{plant.num_positions()}: the task's scene changed since it was recorded"
        )
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration, prefix=prefix)
    )
    frame_meshcat(meshcat, config)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    visualizer_context = visualizer.GetMyContextFromRoot(context)
    rate = float(episode.attrs.get("record_rate_hz", 100.0))
    visualizer.StartRecording()
    for k, q in enumerate(positions):
        context.SetTime(k / rate)
        plant.SetPositions(plant_context, q)
        visualizer.ForcedPublish(visualizer_context)
    visualizer.StopRecording()
    visualizer.PublishRecording()


def write_camera_video(episode: Episode, path: str | Path, *, fps: float | None = None) -> Path:
    """Writes the camera streams side by side (gripper | overhead) as an MP4 ('mp4v') at the record rate."""
    path = Path(path)
    if not episode.images:
        raise ValueError("the episode was read without its images")
    streams = [episode.images[name] for name in VIDEO_CAMERAS]
    heights = {frames.shape[1] for frames in streams}
    if len(heights) != 1:
        raise ValueError(f"the cameras' image heights differ ({sorted(heights)}): cannot put them side by side")
    fps = float(episode.attrs.get("record_rate_hz", 100.0)) if fps is None else fps
    height = streams[0].shape[1]
    width = sum(frames.shape[2] for frames in streams)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise OSError(f"OpenCV cannot write an mp4v video to {path}")
    try:
        for k in range(len(episode)):
            frame = np.concatenate([frames[k] for frames in streams], axis=1)
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
    return path


def describe(episode: Episode) -> dict:
    """A one-line summary of an episode (what ``biact-drake replay`` prints)."""
    rate = float(episode.attrs.get("record_rate_hz", 100.0))
    return {
        "task": episode.attrs.get("task"),
        "object": episode.attrs.get("object"),
        "steps": len(episode),
        "seconds": len(episode) / rate,
        "record_rate_hz": rate,
        "images": {name: list(frames.shape[1:3]) for name, frames in episode.images.items()},
        "plant_positions": episode.plant_positions is not None,
        **{k: v for k, v in episode.attrs.items() if k.startswith("success_")},
    }


def write_frame_strip(
    episode: Episode, path: str | Path, *, count: int = 6, camera: str = "overhead", scale: int = 2
) -> Path:
    """Writes ``count`` evenly spaced frames of one camera side by side as a PNG (a small picture of
    what happened, e.g. for a report), each upscaled ``scale`` times and stamped with its time."""
    path = Path(path)
    if camera not in episode.images:
        raise ValueError(f"the episode has no {camera!r} images (read it with images=True)")
    frames = episode.images[camera]
    rate = float(episode.attrs.get("record_rate_hz", 100.0))
    picks = np.linspace(0, len(frames) - 1, count).round().astype(int)
    tiles = []
    for k in picks:
        tile = cv2.resize(frames[k], None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        tile = cv2.cvtColor(tile, cv2.COLOR_RGB2BGR)
        cv2.putText(tile, f"{k / rate:.1f} s", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    if not cv2.imwrite(str(path), np.concatenate(tiles, axis=1)):
        raise OSError(f"OpenCV cannot write {path}")
    return path


def write_joint_plot(episode: Episode, path: str | Path) -> Path:
    """Plots the follower's θ and τ̂ against the command it tracked (the episode's action: the
    leader's in teleoperation, the policy's or the oracle's in autonomous mode), one column per joint.
    The torque row shows −τ of the command: the force channel drives τ̂_command + τ̂_follower → 0."""
    from matplotlib.figure import Figure

    from biact_drake.config import JOINT_NAMES

    path = Path(path)
    rate = float(episode.attrs.get("record_rate_hz", 100.0))
    t = np.arange(len(episode)) / rate
    fig = Figure(figsize=(15, 5), layout="constrained")
    axes = fig.subplots(2, 5, sharex=True)
    for j, name in enumerate(JOINT_NAMES):
        for row, (offset, sign, unit) in enumerate(((0, 1, "θ (rad)"), (10, -1, "τ̂ (N·m)"))):
            ax = axes[row, j]
            ax.plot(t, sign * episode.action[:, offset + j], "k--", lw=1, label=("command", "−command")[row])
            ax.plot(t, episode.follower[:, offset + j], lw=1, label="follower")
            ax.grid(True, alpha=0.3)
            if j == 0:
                ax.set_ylabel(unit)
        axes[0, j].set_title(name)
        axes[1, j].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize="small")
    axes[1, 0].legend(fontsize="small")
    fig.suptitle(f"{episode.attrs.get('task', '')} · {episode.attrs.get('object', '')}")
    fig.savefig(path, dpi=80)
    return path
