"""Running one scripted demonstration of a task in the bilateral station, judged from the
simulator's true state. A caller adds its own systems to the diagram (``add_systems``: the data
layer adds the episode recorder, :func:`biact_drake.data.demonstrations.run_demonstration`)."""

from __future__ import annotations

import dataclasses as dc
import time
from collections.abc import Callable, Sequence

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from biact_drake.station.builders import MakeBilateralStation
from biact_drake.station.config import CameraConfig, StationConfig
from biact_drake.tasks import get_task, judge_run
from biact_drake.tasks.disturbances import NUDGE_SECONDS, NudgeForces, combined_forces, nudge_path
from biact_drake.tasks.grasping import GraspPlan, ScriptedGraspOperator
from biact_drake.tasks.grip_by_feel import check_touch_rate
from biact_drake.tasks.pick_place import STAND_XY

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
    added: object = None  # what the caller's add_systems returned (e.g. the episode recorder)


def run_scripted_demonstration(
    task: str,
    object_name: str | None = None,
    seed: int = 0,
    config: StationConfig | None = None,
    *,
    cameras: CameraConfig | None = None,
    add_systems: Callable[[DiagramBuilder, object], object] | None = None,
    meshcat=None,
    plan: GraspPlan | None = None,
    grasp_opening: str = "fitted",
    object_color: Sequence[float] | None = None,
    stand_offset: Sequence[float] | None = None,
    nudge_mm: float = 0.0,
    touch_rate: float = 0.0,
) -> Demonstration:
    """One scripted demonstration of ``task``, judged from the simulator's state.

    ``plan`` replaces the task's scripted plan for ``seed`` (e.g. one that over-opens the drawer);
    ``grasp_opening`` is how the scripted operator opens the gripper (pick_place.GRASP_OPENINGS);
    ``cameras`` gives the station its two cameras, and ``object_color`` (R, G, B) paints the object
    that colour in their images (None: its own). ``stand_offset`` (m, world x, y) moves the stand,
    the object on it and the operator's approach (a task that :attr:`~biact_drake.tasks.Task.moves_stand`).
    ``nudge_mm`` nudges the object with its stand during the approach, in the direction and at the
    moment an evaluation's nudge of the same seed has (:func:`~biact_drake.tasks.disturbances.nudge_path`),
    and the operator re-grasps it where it went (a task that :attr:`~biact_drake.tasks.Task.follows_nudge`;
    a ``plan`` given beside it is followed as it is, blind to the nudge).
    ``touch_rate`` (rad/s) has the demonstrator touch the object gently before it squeezes (a task
    that :attr:`~biact_drake.tasks.Task.takes_touch`; 0: none).
    ``add_systems(builder, station)``, if given, adds
    the caller's systems beside the station (the station is the builder's system "station"); what
    it returns is the demonstration's ``added``.
    """
    config = config or StationConfig()
    spec = get_task(task)
    object_name = object_name or spec.default_objects[0]
    home = np.asarray(config.initial_positions, dtype=float)
    options = {}
    if stand_offset is not None and any(stand_offset):
        spec.check_stand_moves()
        if plan is not None:
            raise ValueError("give the stand offset to the plan (make_plan's stand_offset), not beside a plan")
        options["stand_offset"] = tuple(float(v) for v in stand_offset)
    if touch_rate != 0:
        spec.check_takes_touch()
        check_touch_rate(touch_rate)
        if plan is not None:
            raise ValueError("give the touch rate to the plan (make_plan's touch_rate), not beside a plan")
        options["touch_rate"] = float(touch_rate)
    path = None
    if nudge_mm > 0:
        spec.check_follows_nudge()
        if plan is not None and plan.stand_xy is not None:
            stand_xy = np.asarray(plan.stand_xy, dtype=float)
        else:
            stand_xy = STAND_XY + np.asarray(options.get("stand_offset", (0.0, 0.0)))
        path, nudge_start, direction = nudge_path(nudge_mm / 1000.0, seed, stand_xy)
        options["nudge"] = (nudge_start, NUDGE_SECONDS, direction * nudge_mm / 1000.0)
    plan = plan or spec.make_plan(object_name, seed, home, grasp_opening=grasp_opening, **options)
    # The stand where the plan put it (only a task that moves its stand is asked to), on its sliding
    # joint for a nudge.
    placed = {"stand_xy": plan.stand_xy} if spec.moves_stand and plan.stand_xy is not None else {}
    if path is not None:
        placed["movable_stand"] = True
    scene, scene_forces = spec.make_scene(object_name, plan.object_pose, **placed), spec.scene_forces
    if path is not None:
        scene_forces = combined_forces(scene_forces, lambda plant: NudgeForces(plant, path))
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
            cameras=cameras,
            object_color=object_color,
            painted_models=[object_name],
        ),
    )
    names = ("plant_state", "follower_state", "leader_state", "hand_torque", "follower_contact_torque")
    loggers = {name: LogVectorOutput(station.GetOutputPort(name), builder, JUDGE_PERIOD) for name in names}
    added = add_systems(builder, station) if add_systems is not None else None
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
    stages, positions = judge_run(
        spec, object_name, station, context, times, signals["plant_state"], signals["follower_contact_torque"]
    )
    return Demonstration(task, object_name, seed, duration, stages, times, positions, signals, wall, added)
