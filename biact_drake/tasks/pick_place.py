"""The paper's pick-and-place task: scene, a scripted operator with human-like variation, judges.

Layout (follower base frame = world, metres): the pick stand at STAND_XY and the place circle
at CIRCLE_XY, 0.285 m apart, both within the reach of a gripper pointing down.

The operator acts only through the leader (the hand's spring-damper, :mod:`biact_drake.operator`):
it moves the arm along a Cartesian plan turned into joint targets by closed-form IK, and it
closes the gripper until it *feels* enough reaction torque through the leader's gripper, then
holds that grip. A soft object is squeezed further before that happens, so the demonstrations
carry the object's hardness in the force channel.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem

from biact_drake.config import NUM_JOINTS
from biact_drake.operator import WaypointPlan, minimum_jerk
from biact_drake.resources import model_url
from biact_drake.tasks.kinematics import gripper_angle_for_gap, reachable_ik
from biact_drake.tasks.objects import OBJECTS, ObjectSpec, add_object, object_body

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


def table_rest_height(spec: ObjectSpec) -> float:
    return spec.rest_height


def pick_place_scene(object_name: str, pose: RigidTransform | None = None):
    """Scene hook: the stand, the circle and the object resting on the stand (or at ``pose``)."""
    spec = OBJECTS[object_name] if object_name in OBJECTS else None
    if spec is None:
        raise ValueError(f"unknown object {object_name!r}; the objects are {', '.join(OBJECTS)}")

    def scene(plant: MultibodyPlant, parser: Parser) -> None:
        stand = parser.AddModels(url=model_url("pick_stand.sdf"))[0]
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("stand", stand), RigidTransform([*STAND_XY, 0.0]))
        circle = parser.AddModels(url=model_url("place_circle.sdf"))[0]
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("circle", circle), RigidTransform([*CIRCLE_XY, 0.0]))
        add_object(plant, parser, object_name)
        X_WO = pose if pose is not None else RigidTransform([*STAND_XY, rest_height_on_stand(spec) + 0.001])
        plant.SetDefaultFloatingBaseBodyPose(object_body(plant, object_name), X_WO)

    return scene


@dc.dataclass(frozen=True)
class PickPlacePlan:
    """One demonstration's script: the arm's joint plan and the grip's timing and feel."""

    object_name: str
    arm: WaypointPlan  # all five joints; the gripper column is the open/close schedule
    close_start: float  # s: the gripper starts closing
    close_end: float  # s: the lift starts here, or as soon after as the grip is felt
    open_start: float  # s: the gripper starts opening
    open_duration: float
    gripper_open: float  # rad
    close_rate: float  # rad/s while closing
    grip_torque: float  # N·m felt on the leader's gripper that ends the closing
    object_pose: RigidTransform  # where the object starts (jittered)
    duration: float


def make_pick_place_plan(object_name: str, seed: int, home) -> PickPlacePlan:
    """A demonstration with human-like variation: timing, path, grip and object pose."""
    spec = OBJECTS[object_name]
    rng = np.random.default_rng(seed)
    home = np.asarray(home, dtype=float)
    # Leave room for the operator to wait a moment for a grip (PickPlaceOperator.MAX_WAIT).
    total = rng.uniform(DURATION_RANGE[0] + 0.05, DURATION_RANGE[1] - 0.45)
    start = 0.2
    nominal = np.array([1.3, 0.8, 1.2, 0.7, 1.6, 0.8, 0.5, 0.5, 1.0])  # approach … home
    phases = nominal * rng.uniform(0.9, 1.1, size=nominal.size)
    phases *= (total - start) / phases.sum()

    jitter = rng.uniform(-0.002, 0.002, size=2)
    yaw = rng.uniform(-np.pi, np.pi)
    object_xy = STAND_XY + jitter
    object_pose = RigidTransform(RollPitchYaw(0, 0, yaw), [*object_xy, rest_height_on_stand(spec) + 0.001])
    grasp_z = rest_height_on_stand(spec) + grasp_offset(spec) + rng.uniform(-0.002, 0.003)
    release_z = max(table_rest_height(spec) + grasp_offset(spec) + rng.uniform(0.005, 0.009), PAD_HALF_LENGTH + 0.004)
    # Hover with the pads' tips 1.2-3.2 cm above the object's top before descending onto it.
    top_above_grip = (spec.height / 2 if spec.shape == "cylinder" else spec.diameter / 2) - grasp_offset(spec)
    hover = top_above_grip + PAD_HALF_LENGTH + rng.uniform(0.012, 0.032)
    lift = rng.uniform(0.05, 0.07)
    gripper_open = gripper_angle_for_gap(spec.diameter + rng.uniform(0.010, 0.014))
    place_xy = CIRCLE_XY + rng.uniform(-0.004, 0.004, size=2)

    def pose(xy, z, gripper):
        return np.append(reachable_ik([xy[0], xy[1], z]), gripper)

    g_home = home[-1]
    points = [
        home,
        pose(object_xy, grasp_z + hover, gripper_open),  # above the object, open
        pose(object_xy, grasp_z, gripper_open),  # at the grasp
        pose(object_xy, grasp_z, gripper_open),  # closing (the grip itself is reactive)
        pose(object_xy, grasp_z + lift, gripper_open),  # lifted
        pose(place_xy, release_z + lift, gripper_open),  # above the circle
        pose(place_xy, release_z, gripper_open),  # at the release height
        pose(place_xy, release_z, gripper_open),  # opening
        pose(place_xy, release_z + lift, gripper_open),  # clear of the object
        home,
    ]
    points[0] = home
    times = start + np.concatenate([[0.0], np.cumsum(phases)])
    points[1][-1] = gripper_open
    points[-1][-1] = g_home
    arm = WaypointPlan(times, points)
    return PickPlacePlan(
        object_name=object_name,
        arm=arm,
        close_start=float(times[2]),
        close_end=float(times[3]),
        open_start=float(times[6]),
        open_duration=float(phases[6]),
        gripper_open=float(gripper_open),
        # Fast enough to close the expected gap in the planned time (a person knows the size).
        close_rate=float(np.clip((gripper_open - gripper_angle_for_gap(spec.diameter) + 0.3) / 0.7, 0.6, 1.8)),
        grip_torque=float(rng.uniform(0.06, 0.08)),
        object_pose=object_pose,
        duration=float(times[-1]),
    )


class PickPlaceOperator(LeafSystem):
    """The scripted operator of one pick-and-place demonstration, updated at 100 Hz.

    The arm joints follow the plan; the gripper closes at ``close_rate`` (eased in over
    ``EASE_IN`` s) from ``close_start`` until the closing torque the hand feels on the leader's
    gripper, smoothed over ``FEEL_TIME_CONSTANT`` s as a hand would, reaches ``grip_torque``;
    it then holds that grip until ``open_start``, when it opens again. If the grip is not felt
    by ``close_end`` the operator waits for it (up to ``MAX_WAIT``) before lifting: the plan's
    clock pauses, so a demonstration can run a little longer than its plan.

    .. pydrake_system::

        name: PickPlaceOperator
        input_ports:
        - hand_torque
        output_ports:
        - hand_target

    ``hand_torque`` is the hand's torque on the leader's motors (what the operator feels);
    ``hand_target`` is [θ* (5), ω* (5)], latched at the last update.
    """

    EASE_IN = 0.4  # s
    FEEL_TIME_CONSTANT = 0.05  # s
    MAX_WAIT = 1.5  # s

    def __init__(self, plan: PickPlacePlan, period: float = 0.01):
        super().__init__()
        self.plan = plan
        self._period = period
        self._target = self.DeclareDiscreteState(np.concatenate(plan.arm.target(0.0)))
        # [gripper command, 1 once the grip is felt, gripper angle when the opening began,
        #  smoothed closing torque felt, seconds waited for the grip]
        self._grip = self.DeclareDiscreteState(np.array([plan.gripper_open, 0.0, plan.gripper_open, 0.0, 0.0]))
        self.hand_torque_input = self.DeclareVectorInputPort("hand_torque", NUM_JOINTS)
        self.DeclareStateOutputPort("hand_target", self._target)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def grip_felt(self, context) -> bool:
        return bool(context.get_discrete_state(self._grip).value()[1])

    def finished(self, context) -> bool:
        """The plan (with any waiting) has run to its end."""
        return context.get_time() - context.get_discrete_state(self._grip).value()[4] >= self.plan.duration

    def _update(self, context, discrete_state):
        plan = self.plan
        grip = discrete_state.get_mutable_value(self._grip)
        command, felt, opened_from, feeling, waited = grip
        t = context.get_time() + 0.5 * self._period - waited  # plan time; the held target is mid-period
        if not felt and plan.close_end <= t < plan.open_start and waited < self.MAX_WAIT:
            waited += self._period
            t -= self._period
        position, rate = plan.arm.target(t)
        if t >= plan.close_start and t < plan.open_start:
            closing_torque = -self.hand_torque_input.Eval(context)[-1]
            feeling += (closing_torque - feeling) * self._period / self.FEEL_TIME_CONSTANT
            # While the fingers speed up the hand feels their inertia, not the object: judge
            # the feel once they close at a steady rate.
            if not felt and t > plan.close_start + self.EASE_IN and feeling >= plan.grip_torque:
                felt = 1.0
            closing_rate = 0.0 if felt else plan.close_rate * min(1.0, (t - plan.close_start) / self.EASE_IN)
            command = max(command - closing_rate * self._period, 0.0)
            opened_from = command
            position[-1], rate[-1] = command, -closing_rate
        elif t >= plan.open_start:
            blend, blend_rate = minimum_jerk((t - plan.open_start) / plan.open_duration)
            span = plan.gripper_open - opened_from
            open_end = plan.open_start + plan.open_duration
            if t < open_end:
                position[-1], rate[-1] = opened_from + blend * span, blend_rate * span / plan.open_duration
        grip[:] = (command, felt, opened_from, feeling, waited)
        discrete_state.get_mutable_value(self._target)[:] = np.concatenate([position, rate])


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
    table_z = table_rest_height(spec)
    move = len(arrived) > 0 and bool(np.all(z[k_pick : arrived[0]] > table_z + 0.01))
    final = object_positions[-1]
    settled = len(times) < 20 or np.linalg.norm(object_positions[-1] - object_positions[-20]) < 0.006
    place = bool(
        move and np.linalg.norm(final[:2] - CIRCLE_XY) < CIRCLE_RADIUS and abs(final[2] - table_z) < 0.006 and settled
    )
    return StageResult(pick=True, move=move, place=place)
