"""The Bi-ACT paper's tasks: scenes, scripted operators and stage judges.

:data:`TASKS` is the one table of them: what a demonstration, a collection, an evaluation or a
replay needs to know about a task comes from its :class:`Task` entry, and
:func:`judge_run` is the one judge of a run (demonstration or policy trial) from the
simulator's true state.
"""

from __future__ import annotations

import dataclasses as dc
from collections.abc import Callable

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant

from biact_drake.core.config import check_number
from biact_drake.core.errors import UserError
from biact_drake.station.plant import SceneHook
from biact_drake.tasks import drawer, grip_by_feel, pick_place
from biact_drake.tasks.grasping import GraspPlan
from biact_drake.tasks.objects import OBJECTS, PAPER_OBJECTS, TRAINED_OBJECTS, check_objects, object_body

STOP_AT_DEMONSTRATION = "demonstration"


@dc.dataclass(frozen=True)
class Task:
    name: str
    stages: tuple[str, ...]
    # Durations of the paper's demonstrations, s.
    duration_range: tuple[float, float]
    # The objects a collection uses when none are named; the first is the default object.
    default_objects: tuple[str, ...]
    # (object, seed, home positions) -> the scripted demonstration, incl. the object's start pose.
    make_plan: Callable[[str, int, np.ndarray], GraspPlan]
    # (object, start pose or None) -> the scene hook.
    make_scene: Callable[[str, RigidTransform | None], SceneHook]
    # plant -> the scene's force system (see MakeBilateralStation's scene_forces), or None.
    scene_forces: Callable | None
    # Whether the scene has the drawer (its opening and derailing are judged).
    has_drawer: bool = False
    # The objects an evaluation of the task runs when none are named (None: the paper's nine).
    evaluated_objects: tuple[str, ...] | None = None
    # Trials per object of an evaluation, the paper's: 10 per object for pick-and-place, 5 for the drawer.
    eval_trials: int = 10
    # The objects ``--objects all`` means (None: the paper's nine).
    all_objects: tuple[str, ...] | None = None
    # Whether the judge reads the pads' squeeze (the follower's contact torques): grip_by_feel's
    # crush limits.
    judges_grip: bool = False
    # Whether make_plan takes a ``stand_offset`` (the stand moved, the operator's approach with it)
    # and make_scene a ``stand_xy``: collections with a stand spread (``collect --stand-spread``).
    moves_stand: bool = False
    # Whether make_plan takes a ``nudge`` (the object nudged during the approach, the operator
    # re-grasping it where it went): collections of nudged demonstrations (``collect --nudge``).
    follows_nudge: bool = False
    # Whether make_plan takes a ``touch_rate``: a demonstrator that touches the object gently
    # before it squeezes (``collect --touch-rate``; grip_by_feel's).
    takes_touch: bool = False

    def check_stand_moves(self, what: str = "a stand offset") -> None:
        """A ValueError unless this task's stand moves (``moves_stand``): for ``what`` asks it to."""
        if not self.moves_stand:
            raise ValueError(f"the {self.name} task's stand does not move: it takes no {what}")

    def check_follows_nudge(self, what: str = "a nudge") -> None:
        """A ValueError unless this task's operator follows a nudge (``follows_nudge``)."""
        if not self.follows_nudge:
            raise ValueError(f"the {self.name} task's operator does not follow a nudge: it takes no {what}")

    def check_takes_touch(self, what: str = "a touch rate") -> None:
        """A ValueError unless this task's demonstrator can touch gently (``takes_touch``)."""
        if not self.takes_touch:
            raise ValueError(f"the {self.name} task's demonstrator has no gentle touch: it takes no {what}")

    def objects_to_evaluate(self, text: str | None = None) -> list[str]:
        """The objects of ``--objects``: ``all`` (the task's all, by default the paper's nine),
        comma-separated names, or (None) the task's evaluated objects; each checked to be one the
        task takes."""
        every = self.all_objects or PAPER_OBJECTS
        if text is None:
            names = list(self.evaluated_objects or every)
        elif text == "all":
            names = list(every)
        else:
            names = [name.strip() for name in text.split(",") if name.strip()]
        try:
            names = check_objects(names)
        except ValueError as error:
            raise UserError(str(error)) from None
        if self.all_objects is not None and not set(names) <= set(self.all_objects):
            raise UserError(f"{self.name}'s objects are {', '.join(self.all_objects)}, got {', '.join(names)}")
        return names

    def stop_time(self, stop_after: str | float | None) -> float | None:
        """The policy's stop time (s) for ``--stop-after``: seconds, or "demonstration" (the task's
        longest demonstration, the upper end of its duration range), or None (never)."""
        if stop_after is None:
            return None
        if stop_after == STOP_AT_DEMONSTRATION:
            return float(self.duration_range[1])
        try:
            seconds = float(stop_after)
        except ValueError:
            raise UserError(f"--stop-after takes seconds or {STOP_AT_DEMONSTRATION!r}, got {stop_after!r}") from None
        check_number("--stop-after", seconds, low=0.0, low_open=True, error=UserError)
        return seconds

    def object_pose(self, object_name: str, seed: int, home) -> RigidTransform:
        """Where the object starts for ``seed``: the pose a collection's demonstration of that seed uses."""
        return self.make_plan(object_name, seed, np.asarray(home, dtype=float)).object_pose

    def judge(
        self, object_name: str, times, object_positions, openings=None, derailed: bool = False, contact_torques=None
    ) -> dict:
        """Stage success (in :attr:`stages` order) from the object's true positions (T × 3) at
        ``times`` (and, for a task that :attr:`judges_grip`, the follower's contact torques, T × 5)."""
        spec = OBJECTS[object_name]
        if self.judges_grip:
            if contact_torques is None:
                raise ValueError(f"the {self.name} task's judge needs the follower's contact torques")
            return grip_by_feel.judge_grip_by_feel(spec, times, object_positions, contact_torques[:, -1]).as_dict()
        if self.has_drawer:
            return drawer.judge_drawer(spec, openings, object_positions, derailed).as_dict()
        return pick_place.judge_pick_place(spec, times, object_positions).as_dict()


TASKS: dict[str, Task] = {
    "pick_place": Task(
        "pick_place",
        pick_place.STAGES,
        pick_place.DURATION_RANGE,
        TRAINED_OBJECTS,
        pick_place.make_pick_place_plan,
        pick_place.pick_place_scene,
        None,
        moves_stand=True,
        follows_nudge=True,
    ),
    "drawer": Task(
        "drawer",
        drawer.STAGES,
        drawer.DURATION_RANGE,
        (drawer.DEFAULT_OBJECT,),
        drawer.make_drawer_plan,
        drawer.drawer_scene,
        drawer.DrawerRails,
        has_drawer=True,
        evaluated_objects=(drawer.DEFAULT_OBJECT,),
        eval_trials=5,
    ),
    "grip_by_feel": Task(
        "grip_by_feel",
        grip_by_feel.STAGES,
        grip_by_feel.DURATION_RANGE,
        grip_by_feel.TRAINED_MEMBERS,
        grip_by_feel.make_grip_by_feel_plan,
        grip_by_feel.grip_by_feel_scene,
        None,
        evaluated_objects=grip_by_feel.MEMBERS,
        all_objects=grip_by_feel.MEMBERS,
        judges_grip=True,
        moves_stand=True,
        follows_nudge=True,
        takes_touch=True,
    ),
}


def get_task(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; the tasks are {', '.join(TASKS)}") from None


def scene_for(
    task: str,
    object_name: str | None = None,
    *,
    stand_offset=(0.0, 0.0),
    pose=None,
    movable_stand: bool = False,
    distractors: int = 0,
    seed: int = 0,
) -> SceneHook | None:
    """The scene hook of ``task`` with ``object_name`` (at ``pose``; None: where the task puts it),
    its stand moved by ``stand_offset``, on a sliding joint where ``movable_stand`` (a nudge pushes
    it), and ``distractors`` other objects on the table (placed from ``seed``). A trial builds its
    scene here, and replay rebuilds a recorded episode's from its attributes."""
    if task.startswith("teleop_"):  # recordings of the teleoperation scenarios
        from biact_drake.station.config import StationConfig
        from biact_drake.station.scenarios import make_scenario

        return make_scenario(task.removeprefix("teleop_"), StationConfig()).scene
    spec = get_task(task)
    if object_name is None:
        if task == "pick_place":
            raise ValueError("the pick_place task needs an object name")
        object_name = spec.default_objects[0]
    # Only what is asked for reaches the task's scene hook (a task registered elsewhere may take
    # neither keyword). A trial's object offset or nudge moves any task's stand, the drawer's too;
    # only a collection refuses a stand spread where the demonstrations' stand stays (moves_stand).
    options = {}
    if any(stand_offset):
        options["stand_xy"] = pick_place.STAND_XY + np.asarray(stand_offset, dtype=float)
    if movable_stand:
        options["movable_stand"] = True
    scene = spec.make_scene(object_name, pose, **options)
    if distractors:
        from biact_drake.tasks.disturbances import with_distractors

        scene = with_distractors(scene, object_name, distractors, seed)
    return scene


def judge_run(
    task: Task,
    object_name: str,
    station,
    root_context,
    times: np.ndarray,
    plant_states: np.ndarray,
    contact_torques: np.ndarray | None = None,
):
    """Judges a run of ``task`` in ``station`` (either station; its context ``root_context`` at the
    run's end) from the plant's states (T × (nq + nv)) sampled at ``times`` (100 Hz), and for a task
    that :attr:`Task.judges_grip` the station's ``follower_contact_torque`` at the same times (T × 5).

    The one judge of demonstrations and policy trials alike: the object's (and drawer's) true
    positions, never what an operator or a policy believes. Returns (stages, object positions T × 3).
    """
    plant = station.GetSubsystemByName("plant")
    positions = object_positions(plant, object_name, plant_states)
    openings, derailed = None, False
    if task.has_drawer:
        slide = plant.GetJointByName("slide", plant.GetModelInstanceByName("drawer"))
        openings = plant_states[:, slide.position_start()]
        rails = station.GetSubsystemByName("scene_forces")
        derailed = rails.derailed(rails.GetMyContextFromRoot(root_context))
    return task.judge(object_name, times, positions, openings, derailed, contact_torques), positions


def object_positions(plant: MultibodyPlant, object_name: str, plant_states: np.ndarray) -> np.ndarray:
    """The object's centre in the world (T × 3) at each of the plant's states (T × (nq + nv))."""
    body = object_body(plant, object_name)
    context = plant.CreateDefaultContext()
    positions = []
    for x in plant_states:
        plant.SetPositionsAndVelocities(context, x)
        positions.append(body.EvalPoseInWorld(context).translation())
    return np.array(positions).reshape(-1, 3)
