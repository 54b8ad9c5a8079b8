"""Replaying a recorded episode: its motion in Meshcat and its two camera streams as one video.

The motion comes from ``/sim/plant_positions``: the episode's scene is rebuilt (from its ``task``,
``object`` and ``stand_offset`` attributes, and a recorded trial's nudge and distractors, through
:func:`biact_drake.tasks.scene_for`, and its stored station config), and the plant is posed
sample by sample while Meshcat records an animation. Nothing is simulated again.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.systems.framework import DiagramBuilder

from biact_drake.core.config import CAMERA_NAMES, JOINT_NAMES
from biact_drake.core.errors import UserError
from biact_drake.data.episodes import NO_OBJECT, Episode, episode_stand_offset, episode_trial_perturbations
from biact_drake.station.builders import frame_meshcat
from biact_drake.station.config import StationConfig, load_station_config
from biact_drake.station.plant import ARM_ROLES, FOLLOWER, AddStationPlant, SceneHook


class NotReplayableError(UserError, ValueError):
    """The episode cannot be posed in its rebuilt scene, or holds nothing for what was asked of it."""


# Left to right in the replay video.
VIDEO_CAMERAS = CAMERA_NAMES
NO_OBJECT_NAMES = ("", NO_OBJECT)


def episode_object(attrs: dict) -> str | None:
    """The episode's object name, or None for a task without one."""
    name = str(attrs.get("object", ""))
    return None if name.lower() in NO_OBJECT_NAMES else name


def scene_for_episode(attrs: dict) -> SceneHook | None:
    """The scene hook the episode was recorded in, from its ``task``, ``object`` and
    ``stand_offset`` attributes, and a recorded trial's ``nudge_mm``, ``distractors`` and ``seed``."""
    from biact_drake.tasks import scene_for

    nudge_mm, distractors = episode_trial_perturbations(attrs)
    return scene_for(
        str(attrs["task"]),
        episode_object(attrs),
        stand_offset=episode_stand_offset(attrs),
        movable_stand=nudge_mm > 0,
        distractors=distractors,
        seed=int(attrs["seed"]) if distractors else 0,
    )


def station_config_for_episode(attrs: dict) -> StationConfig:
    """The station config stored in the episode (``station_config`` YAML), else the default one."""
    text = attrs.get("station_config")
    return load_station_config(data=text) if text else StationConfig()


def station_roles(attrs: dict) -> tuple[str, ...]:
    """The arms the episode's plant held: both in teleoperation, the follower alone when a policy drove it."""
    return (FOLLOWER,) if attrs.get("station_mode") == "autonomous" else ARM_ROLES


def _add_episode_plant(builder: DiagramBuilder, episode: Episode) -> tuple:
    """Adds the episode's scene, rebuilt, to ``builder``: (plant, scene_graph, station config, the
    recorded plant positions T × nq), or a NotReplayableError when the episode cannot be posed in it."""
    positions = episode.plant_positions
    if positions is None:
        raise NotReplayableError(
            "the episode has no /sim/plant_positions to replay (it was not recorded by the simulator)"
        )
    config = station_config_for_episode(episode.attrs)
    try:
        scene = scene_for_episode(episode.attrs)
    except ValueError as error:  # a task or object this version does not know
        raise NotReplayableError(f"cannot rebuild the episode's scene: {error}") from None
    plant, scene_graph, _ = AddStationPlant(builder, config, scene, station_roles(episode.attrs))
    if positions.shape[1] != plant.num_positions():
        raise NotReplayableError(
            f"the episode records {positions.shape[1]} plant positions but its rebuilt scene has "
            f"{plant.num_positions()}: the task's scene changed since it was recorded"
        )
    return plant, scene_graph, config, positions


def replay_in_meshcat(episode: Episode, meshcat: Meshcat, *, prefix: str = "replay") -> None:
    """Poses the episode's scene at every recorded sample and leaves the animation in ``meshcat``.

    Afterwards ``meshcat.StaticHtml()`` is a self-contained page that plays the episode.
    """
    builder = DiagramBuilder()
    plant, scene_graph, config, positions = _add_episode_plant(builder, episode)
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration, prefix=prefix)
    )
    frame_meshcat(meshcat, config)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    visualizer_context = visualizer.GetMyContextFromRoot(context)
    rate = episode.record_rate_hz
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
    fps = episode.record_rate_hz if fps is None else fps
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
    rate = episode.record_rate_hz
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
    rate = episode.record_rate_hz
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

    from biact_drake.core.config import JOINT_NAMES

    path = Path(path)
    rate = episode.record_rate_hz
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


# Columns of :func:`grasp_track`'s table (and of the CSV ``biact-drake replay --grasp`` writes).
GRASP_TRACK_COLUMNS = (
    "time_s",
    "gripper_x_m", "gripper_y_m", "gripper_z_m",
    "object_x_m", "object_y_m", "object_z_m",
    "beside_m", "above_m",
    "gripper_angle_rad", "gripper_command_rad",
)  # fmt: skip


def grasp_track(episode: Episode) -> np.ndarray:
    """Where the follower's gripper point (midway between the finger pads' centres, the point the
    scripted operators aim at the object) was against the object's centre, sample by sample:
    T × len(GRASP_TRACK_COLUMNS), world frame, from ``/sim/plant_positions``.

    ``beside_m`` is the horizontal distance between the two, ``above_m`` the gripper point's height
    over the object's centre (the operators grip each of the nine objects at its centre height).
    How far a policy's grasps missed (docs/results.md) is read from it.
    """
    from biact_drake.tasks.kinematics import PAD_CENTRE
    from biact_drake.tasks.objects import object_body

    name = episode_object(episode.attrs)
    if name is None:
        raise NotReplayableError(f"the episode ({episode.attrs.get('task')}) has no object: nothing to grasp")
    plant, _, _, positions = _add_episode_plant(DiagramBuilder(), episode)
    context = plant.CreateDefaultContext()
    wrist = plant.GetFrameByName("link5", plant.GetModelInstanceByName(FOLLOWER))
    body = object_body(plant, name)
    rate = episode.record_rate_hz
    rows = []
    for k, q in enumerate(positions):
        plant.SetPositions(context, q)
        gripper = wrist.CalcPoseInWorld(context).multiply([PAD_CENTRE, 0.0, 0.0])
        centre = body.EvalPoseInWorld(context).translation()
        offset = gripper - centre
        rows.append([k / rate, *gripper, *centre, np.hypot(offset[0], offset[1]), offset[2]])
    gripper_index = JOINT_NAMES.index("gripper")
    angles = np.stack([episode.follower[:, gripper_index], episode.action[:, gripper_index]], axis=1)
    return np.concatenate([np.array(rows), angles], axis=1)


def closest_approach(track: np.ndarray) -> dict:
    """The sample of a :func:`grasp_track` where the gripper point came nearest the object's
    centre: its time, offsets (mm) and gripper angle (what ``biact-drake replay --grasp`` prints)."""
    column = {name: i for i, name in enumerate(GRASP_TRACK_COLUMNS)}
    k = int(np.argmin(np.hypot(track[:, column["beside_m"]], track[:, column["above_m"]])))
    return {
        "time_s": float(track[k, column["time_s"]]),
        "beside_mm": 1000.0 * float(track[k, column["beside_m"]]),
        "above_mm": 1000.0 * float(track[k, column["above_m"]]),
        "gripper_angle_rad": float(track[k, column["gripper_angle_rad"]]),
    }


def write_grasp_track(episode: Episode, path: str | Path) -> tuple[Path, dict]:
    """Writes :func:`grasp_track` as a CSV; returns the path and its :func:`closest_approach`."""
    path = Path(path)
    track = grasp_track(episode)
    np.savetxt(path, track, delimiter=",", header=",".join(GRASP_TRACK_COLUMNS), comments="", fmt="%.6g")
    return path, closest_approach(track)
