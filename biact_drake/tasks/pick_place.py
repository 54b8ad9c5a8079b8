"""The paper's pick-and-place task: scene, a scripted operator with human-like variation, judges.

Layout (follower base frame = world, metres): the pick stand at STAND_XY and the place circle
at CIRCLE_XY, 0.285 m apart, both within the reach of a gripper pointing down.

The operator (:class:`~biact_drake.tasks.grasping.ScriptedGraspOperator`) acts only through the
leader (the hand's spring-damper, :mod:`biact_drake.operator`): it moves the arm along a
Cartesian plan turned into joint targets by closed-form IK, and it closes the gripper until it
*feels* enough reaction torque through the leader's gripper, then holds that grip. A soft object is squeezed further before that happens, so the demonstrations
carry the object's hardness in the force channel.
"""

from __future__ import annotations

import dataclasses as dc
from collections.abc import Sequence

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from biact_drake.core.resources import model_url
from biact_drake.station.operator import WaypointPlan
from biact_drake.tasks.disturbances import mount_stand
from biact_drake.tasks.grasping import Grasp, GraspPlan
from biact_drake.tasks.kinematics import GRIPPER_MAX, gripper_angle_for_gap, reachable_ik
from biact_drake.tasks.objects import OBJECTS, ObjectSpec, add_object, set_default_object_pose

STAND_XY = np.array([0.13, -0.1425])
CIRCLE_XY = np.array([0.13, 0.1425])
CIRCLE_RADIUS = 0.035
PIN_TOP = 0.030  # the stand's pins, above the table
PIN_CENTRE_HEIGHT, PIN_RADIUS, PIN_OFFSET = 0.028, 0.002, 0.0075 * np.sqrt(2)
# The pads reach 22.5 mm below the gripper point: release high enough to clear the table.
PAD_HALF_LENGTH = 0.0225
DURATION_RANGE = (8.4, 9.3)  # s, the paper's demonstrations
STAGES = ("pick", "move", "place")


def rest_height_on_stand(spec: ObjectSpec) -> float:
    """Height of the object's centre when it rests on the stand's four pins."""
    if spec.shape == "cylinder":
        return PIN_TOP + spec.height / 2
    if spec.shape == "lobed":  # stands on its flat base
        return PIN_TOP + spec.rest_height
    r = spec.diameter / 2
    return PIN_CENTRE_HEIGHT + np.sqrt((r + PIN_RADIUS) ** 2 - PIN_OFFSET**2)


def grasp_offset(spec: ObjectSpec) -> float:
    """Where the pads grip, above the object's centre: tall objects are gripped 30 mm below the
    top, so that the wrist clears them (the pads' centre sits 24 mm below the wrist's housing)."""
    if spec.shape != "cylinder":
        return 0.0
    return max(0.0, spec.height / 2 - 0.03)


def pick_place_scene(
    object_name: str, pose: RigidTransform | None = None, *, movable_stand: bool = False, stand_xy=None
):
    """Scene hook: the stand, the circle and the object resting on the stand (or at ``pose``);
    ``movable_stand``: the stand slides on a joint (a nudge, :mod:`biact_drake.tasks.disturbances`);
    ``stand_xy``: where the stand is (default ``STAND_XY``; an object offset moves it with the object)."""
    if object_name not in OBJECTS:
        raise ValueError(f"unknown object {object_name!r}; the objects are {', '.join(OBJECTS)}")

    def scene(plant: MultibodyPlant, parser: Parser) -> None:
        add_object_on_stand(plant, parser, object_name, pose, movable_stand=movable_stand, stand_xy=stand_xy)
        circle = parser.AddModels(url=model_url("place_circle.sdf"))[0]
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("circle", circle), RigidTransform([*CIRCLE_XY, 0.0]))

    return scene


def add_object_on_stand(
    plant: MultibodyPlant,
    parser: Parser,
    object_name: str,
    pose: RigidTransform | None,
    *,
    movable_stand: bool = False,
    stand_xy=None,
) -> None:
    """The pick stand at ``stand_xy`` (default ``STAND_XY``; welded, or sliding: ``movable_stand``),
    and the object resting on it (or at ``pose``), for any task's scene."""
    stand_xy = STAND_XY if stand_xy is None else np.asarray(stand_xy, dtype=float)
    stand = parser.AddModels(url=model_url("pick_stand.sdf"))[0]
    mount_stand(plant, stand, stand_xy, movable=movable_stand)
    add_object(plant, parser, object_name)
    X_WO = pose if pose is not None else RigidTransform([*stand_xy, rest_height_on_stand(OBJECTS[object_name]) + 0.001])
    set_default_object_pose(plant, object_name, X_WO)


# A nudged object (:func:`biact_drake.tasks.disturbances.nudge_path`): the operator sees it move
# this long after the nudge starts, halts the arm where it is, and re-aims above the object where
# it came to rest, arriving no sooner than NUDGE_REAIM_S after the halt nor NUDGE_SETTLE_S after the
# nudge ended; the rest of the demonstration follows, later by as much.
NUDGE_REACTION_S = 0.25
NUDGE_REAIM_S = 0.6
NUDGE_SETTLE_S = 0.1


def make_pick_place_plan(
    object_name: str,
    seed: int,
    home,
    *,
    grasp_opening: str = "fitted",
    stand_offset=(0.0, 0.0),
    nudge: tuple[float, float, Sequence[float]] | None = None,
) -> GraspPlan:
    """A demonstration with human-like variation: timing, path, grip and object pose.

    ``grasp_opening`` is how the operator opens the gripper before the grasp (see
    :data:`GRASP_OPENINGS`); the object's pose, timing and path for a seed are the same either way.
    ``stand_offset`` (m, world x and y) moves the stand and the object on it, and the operator's
    approach, grasp and lift with them; the seed's draws are the same at any offset.
    ``nudge`` (start s, duration s, displacement m in world x, y): the object is nudged during the
    approach, and the operator re-grasps it where it went (:data:`NUDGE_REACTION_S`); the plan's
    ``object_pose`` stays where the object starts.
    """
    check_grasp_opening(grasp_opening)
    spec = OBJECTS[object_name]
    rng = np.random.default_rng(seed)
    home = np.asarray(home, dtype=float)
    # Leave room for the operator to wait a moment for a grip (ScriptedGraspOperator.MAX_WAIT).
    total = rng.uniform(DURATION_RANGE[0] + 0.05, DURATION_RANGE[1] - 0.45)
    start = 0.2
    nominal = np.array([1.3, 0.8, 1.2, 0.7, 1.6, 0.8, 0.5, 0.5, 1.0])  # approach … swing home
    phases = nominal * rng.uniform(0.9, 1.1, size=nominal.size)
    # The hand relaxes the gripper only once the arm is home (a fixed 0.3 s share, drawn from no
    # random number, so that a seed's object pose and waypoints stay what they were before this
    # phase existed; the other phases shrink by about 3 % to make room).
    phases = np.append(phases, 0.3)
    phases *= (total - start) / phases.sum()

    jitter = rng.uniform(-0.002, 0.002, size=2)
    yaw = rng.uniform(-np.pi, np.pi)
    stand_xy = STAND_XY + np.asarray(stand_offset, dtype=float)
    object_xy = stand_xy + jitter
    object_pose = RigidTransform(RollPitchYaw(0, 0, yaw), [*object_xy, rest_height_on_stand(spec) + 0.001])
    grasp_z = rest_height_on_stand(spec) + grasp_offset(spec) + rng.uniform(-0.002, 0.003)
    release_z = max(spec.rest_height + grasp_offset(spec) + rng.uniform(0.005, 0.009), PAD_HALF_LENGTH + 0.004)
    # Hover with the pads' tips 1.2-3.2 cm above the object's top before descending onto it.
    top_above_grip = (spec.height / 2 if spec.shape == "cylinder" else spec.diameter / 2) - grasp_offset(spec)
    hover = top_above_grip + PAD_HALF_LENGTH + rng.uniform(0.012, 0.032)
    lift = rng.uniform(0.05, 0.07)
    gripper_open = opening_for(grasp_opening, spec.diameter + rng.uniform(0.010, 0.014))
    place_xy = CIRCLE_XY + rng.uniform(-0.004, 0.004, size=2)
    # After the release the pads rise 2-3 cm clear of the placed object's top before the arm swings
    # home: lower, the swing's fingers can brush the object (a 66 mm softball) off its place. The
    # gripper stays open through the swing: fingers closing while still beside the object can catch
    # it and carry it off (a policy copying a closing return did so with the canelé).
    placed_top = spec.rest_height + grasp_offset(spec) + top_above_grip
    clear_z = max(release_z + lift, placed_top + PAD_HALF_LENGTH + rng.uniform(0.02, 0.03))

    def pose(xy, z, gripper):
        return np.append(reachable_ik([xy[0], xy[1], z]), gripper)

    def pick(xy):
        return [
            pose(xy, grasp_z + hover, gripper_open),  # above the object, open
            pose(xy, grasp_z, gripper_open),  # at the grasp
            pose(xy, grasp_z, gripper_open),  # closing (the grip itself is reactive)
            pose(xy, grasp_z + lift, gripper_open),  # lifted
        ]

    points = [
        home,
        *pick(object_xy),
        pose(place_xy, release_z + lift, gripper_open),  # above the circle
        pose(place_xy, release_z, gripper_open),  # at the release height
        pose(place_xy, release_z, gripper_open),  # opening
        pose(place_xy, clear_z, gripper_open),  # clear of the object
        np.append(home[:-1], gripper_open),  # home, still open
        home,  # the gripper relaxed
    ]
    times = start + np.concatenate([[0.0], np.cumsum(phases)])
    grasp_times = times
    if nudge is None:
        arm = WaypointPlan(times, points)
    else:
        nudge_start, nudge_seconds, displacement = nudge
        moved_pick = pick(object_xy + np.asarray(displacement, dtype=float))
        arm, delay = _follow_nudge(WaypointPlan(times, points), moved_pick, nudge_start, nudge_seconds)
        grasp_times = times + delay
    grasp = Grasp(
        close_start=float(grasp_times[2]),
        close_end=float(grasp_times[3]),
        open_start=float(grasp_times[6]),
        open_duration=float(phases[6]),
        gripper_open=float(gripper_open),
        close_rate=closing_rate_for(gripper_open, spec.diameter),
        grip_torque=float(rng.uniform(0.06, 0.08)),
    )
    return GraspPlan(arm, (grasp,), float(arm.duration), object_name, object_pose, stand_xy)


def _follow_nudge(
    plan: WaypointPlan, moved_pick: list[np.ndarray], nudge_start: float, nudge_seconds: float
) -> tuple[WaypointPlan, float]:
    """``plan`` (home, then the four pick waypoints, then the rest) re-aimed at a nudged object:
    the arm halts where it is when the operator sees the nudge, goes above the object where it came
    to rest, and from there follows the plan's phases with the pick at ``moved_pick``. Returns the
    new plan and the delay of every waypoint after the halt."""
    times, points = plan.times, list(plan.positions)
    seen = nudge_start + NUDGE_REACTION_S
    kept = int(np.searchsorted(times, seen))  # the waypoints already reached
    if kept > 2:
        raise ValueError(f"the nudge is seen at {seen:.2f} s, after the descent onto the object ended")
    above = max(times[1], seen + NUDGE_REAIM_S, nudge_start + nudge_seconds + NUDGE_SETTLE_S)
    delay = float(above - times[1])
    halted, _ = plan.target(seen)
    new_times = [*times[:kept], seen, *(times[1:] + delay)]
    new_points = [*points[:kept], halted, *moved_pick, *points[5:]]
    return WaypointPlan(new_times, new_points), delay


# How the scripted operator opens the gripper before a grasp:
# - "fitted": to the object's width plus 10-14 mm, as a person who sizes the grasp by eye
#   (the foam ball 1.6 rad, the softball 2.75 rad: the demonstrations hold two openings);
# - "full": all the way (GRIPPER_MAX) for every object; the grip then closes until it is felt,
#   so the opening says nothing about the object and the contact torque says when to stop.
GRASP_OPENINGS = ("fitted", "full")


def check_grasp_opening(grasp_opening: str) -> None:
    if grasp_opening not in GRASP_OPENINGS:
        raise ValueError(f"unknown grasp opening {grasp_opening!r}; choose one of {', '.join(GRASP_OPENINGS)}")


def opening_for(grasp_opening: str, fitted_gap: float) -> float:
    """The gripper angle the operator opens to before a grasp whose fitted gap is ``fitted_gap`` (m)."""
    return GRIPPER_MAX if grasp_opening == "full" else gripper_angle_for_gap(fitted_gap)


def closing_rate_for(gripper_open: float, width: float) -> float:
    """Fast enough to close onto ``width`` in the planned time (a person knows the size)."""
    return float(np.clip((gripper_open - gripper_angle_for_gap(width) + 0.3) / 0.7, 0.6, 1.8))


@dc.dataclass
class StageResult:
    pick: bool
    move: bool
    place: bool

    def as_dict(self) -> dict[str, bool]:
        return dc.asdict(self)


def judge_pick_place(spec: ObjectSpec, times: np.ndarray, object_positions: np.ndarray) -> StageResult:
    """Stage success from the object's true positions (T × 3), never from what a policy says.

    - pick: the object rose 2 cm above where it rested on the stand.
    - move: after the pick, it reached the air above the place circle without touching down
      on the way (its centre stayed ≥ 1 cm above its resting height on the table).
    - place: it ends at rest on the table with its centre inside the circle. A drop outside the
      circle fails this stage (and, if before the circle, the move stage too). "At rest" means
      slower than 3 cm/s over the last 0.2 s: Drake's contact has no rolling resistance, so a
      ball may keep creeping slowly inside the circle's rim after it settles.
    """
    start = object_positions[min(30, len(object_positions) - 1)]
    z = object_positions[:, 2]
    lifted = np.nonzero(z > start[2] + 0.02)[0]
    if len(lifted) == 0:
        return StageResult(False, False, False)
    k_pick = lifted[0]
    to_circle = np.linalg.norm(object_positions[:, :2] - CIRCLE_XY, axis=1)
    arrived = np.nonzero((np.arange(len(z)) > k_pick) & (to_circle < CIRCLE_RADIUS))[0]
    table_z = spec.rest_height
    move = len(arrived) > 0 and bool(np.all(z[k_pick : arrived[0]] > table_z + 0.01))
    final = object_positions[-1]
    settled = len(times) < 20 or np.linalg.norm(object_positions[-1] - object_positions[-20]) < 0.006
    place = bool(
        move and np.linalg.norm(final[:2] - CIRCLE_XY) < CIRCLE_RADIUS and abs(final[2] - table_z) < 0.006 and settled
    )
    return StageResult(pick=True, move=move, place=place)
