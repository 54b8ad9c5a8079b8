"""Running one scripted demonstration of a task in the bilateral station, optionally recorded."""

from __future__ import annotations

import dataclasses as dc
import time
from collections.abc import Sequence

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from biact_drake.config import CameraConfig, RecorderConfig, StationConfig
from biact_drake.episodes import OWN_COLOR, Episode
from biact_drake.recorder import AddEpisodeRecorder
from biact_drake.station import MakeBilateralStation
from biact_drake.tasks import get_task, judge_run
from biact_drake.tasks.grasping import GraspPlan, ScriptedGraspOperator

JUDGE_PERIOD = 0.01  # s: the judges read the true state on the 100 Hz grid


@dc.dataclass
class Demonstration:
    task: str
    object_name: str
    seed: int
    duration: float
    stages: dict[str, bool]
    times: np.ndarray  # 100 Hz
    object_positions: np.ndarray  # (T, 3), the simulator's truth
    signals: dict[str, np.ndarray]  # 100 Hz logs by station output name
    wall_seconds: float
    episode: Episode | None = None  # when recorded


def run_pick_place(object_name: str, seed: int = 0, config: StationConfig | None = None, **kwargs) -> Demonstration:
    """One scripted pick-and-place demonstration (see :func:`run_demonstration`)."""
    return run_demonstration("pick_place", object_name, seed, config, **kwargs)


def run_demonstration(
    task: str,
    object_name: str | None = None,
    seed: int = 0,
    config: StationConfig | None = None,
    *,
    record: bool = False,
    cameras: CameraConfig | None = None,
    recorder: RecorderConfig | None = None,
    meshcat=None,
    plan: GraspPlan | None = None,
    grasp_opening: str = "fitted",
    object_color: Sequence[float] | None = None,
) -> Demonstration:
    """One scripted demonstration of ``task``, judged from the simulator's state.

    ``plan`` replaces the task's scripted plan for ``seed`` (e.g. one that over-opens the drawer);
    ``grasp_opening`` is how the scripted operator opens the gripper (pick_place.GRASP_OPENINGS);
    ``object_color`` (R, G, B) paints the object that colour in the cameras' images (None: its own).

    With ``record``, the demonstration is also recorded with both cameras (``cameras``, the
    paper's 360×640 by default) and returned as ``.episode``, whose attributes carry the task,
    object, seed, duration and ``success_<stage>`` of each stage.
    """
    config = config or StationConfig()
    spec = get_task(task)
    object_name = object_name or spec.default_objects[0]
    home = np.asarray(config.initial_positions, dtype=float)
    plan = plan or spec.make_plan(object_name, seed, home, grasp_opening=grasp_opening)
    scene, scene_forces = spec.make_scene(object_name, plan.object_pose), spec.scene_forces
    if record and cameras is None:
        cameras = CameraConfig()
    operator = ScriptedGraspOperator(plan)
    builder = DiagramBuilder()
    station = builder.AddNamedSystem(
        "station",
        MakeBilateralStation(
            config,
            operator=operator,
            scene=scene,
            scene_forces=scene_forces,
            meshcat=meshcat,
            cameras=cameras if record else None,
            object_color=object_color,
        ),
    )
    names = ("plant_state", "follower_state", "leader_state", "hand_torque")
    loggers = {name: LogVectorOutput(station.GetOutputPort(name), builder, JUDGE_PERIOD) for name in names}
    episode_recorder = AddEpisodeRecorder(builder, station, config, recorder, cameras=cameras) if record else None
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    start = time.perf_counter()
    operator_context = operator.GetMyContextFromRoot(simulator.get_context())
    simulator.AdvanceTo(plan.duration)
    while not operator.finished(operator_context):  # the operator waited for a grip
        simulator.AdvanceTo(simulator.get_context().get_time() + 0.05)
    wall = time.perf_counter() - start
    duration = simulator.get_context().get_time()

    context = simulator.get_context()
    signals = {name: log.FindLog(context).data().T.copy() for name, log in loggers.items()}
    times = loggers["plant_state"].FindLog(context).sample_times()
    stages, positions = judge_run(spec, object_name, station, context, times, signals["plant_state"])
    episode = None
    if episode_recorder is not None:
        attrs = {"task": task, "object": object_name, "seed": seed, "duration_s": duration}
        attrs["grasp_opening"] = grasp_opening
        attrs["object_color"] = OWN_COLOR if object_color is None else [float(c) for c in object_color]
        attrs.update({f"success_{stage}": ok for stage, ok in stages.items()})
        episode = episode_recorder.episode(attrs)
    return Demonstration(task, object_name, seed, duration, stages, times, positions, signals, wall, episode)
