"""``grip_by_feel``: pick-and-place of balls that look the same but need different grips.

Five members of one ball (55 mm, 120 g, one colour, a glossy shell, friction 0.15): under the
shell their cores run from a soft foam to a rigid one (the contact stiffness of the paper's
hardness classes, 800 to 30 000 N/m). The cameras see five identical balls. Every shell cracks
above the same squeeze, :data:`CRUSH_FORCE` (a blown egg, a table-tennis ball): the physics does
not break it, :func:`judge_grip_by_feel` marks the ball crushed when the pads' squeeze (from the
simulator's contact forces) held above it for :data:`CRUSH_HOLD` s, and the trial fails.

What the grip must do depends on the core, which only the hand can feel: the glossy ball needs
about 3 N of squeeze not to slide out of the pads, and squeezing the same depth into a rigid
core takes ten times the force it takes on the soft one. So no gripper angle suits all five:
one deep enough to hold the soft ball cracks the rigid one, and one that spares the rigid ball
lets the soft one slide out (:func:`make_fixed_angle_plan`, the baseline that closes every ball
to one angle, shows it; docs/results.md has its numbers). The scripted demonstrator grips by
feel, as a person does: it closes gently until the torque it feels on the leader's gripper
reaches a firm grip, whatever depth that takes (:class:`~biact_drake.tasks.grasping.ScriptedGraspOperator`);
it never reads a ball's stiffness or crush limit. With a touch rate (``collect --touch-rate``) it
first touches gently, closing slowly over the ball's surface, which it sees (the same on every
member), and squeezes on at its own rate once the touch is past.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform

from biact_drake.core.config import GRIPPER_RADIUS
from biact_drake.tasks.grasping import GraspPlan, ScriptedGraspOperator
from biact_drake.tasks.kinematics import gripper_angle_for_gap
from biact_drake.tasks.objects import ObjectSpec, register_object
from biact_drake.tasks.pick_place import DURATION_RANGE as PICK_PLACE_DURATION_RANGE
from biact_drake.tasks.pick_place import judge_pick_place, make_pick_place_plan, pick_place_scene

STAGES = ("pick", "move", "place", "intact")
DIAMETER, MASS = 0.055, 0.120  # m, kg
FRICTION = 0.15  # a glossy shell
COLOR = (0.85, 0.85, 0.8)
CRUSH_FORCE = 16.0  # N, every member's
CRUSH_HOLD = 0.05  # s: a squeeze must last this long to crush (not the pads' first touch)
# The members by core: its contact stiffness (a HARDNESS_STIFFNESS class), softest first.
CORES = {"very_soft": "very soft", "soft": "soft", "medium": "medium", "firm": "hard-ish", "rigid": "very hard"}
MEMBERS = tuple(f"ball_{core}" for core in CORES)
# The demonstrations' members: the softest and the stiffest; the three between are unseen.
TRAINED_MEMBERS = ("ball_very_soft", "ball_rigid")
# The demonstrator's grip: N·m felt on the leader's gripper that ends its closing, closed gently
# (a faster closing overshoots on a rigid core before the feel catches up).
GRIP_TORQUE = (0.09, 0.10)
CLOSE_RATE = 0.6  # rad/s
# A gentle first touch (``collect --touch-rate``): the span of the pads' gap, from this far
# outside the ball's surface (it looks the same for every member) to this far inside, over which
# the demonstrator closes at the touch rate instead of CLOSE_RATE (m).
TOUCH_GAPS = (0.001, 0.002)
# The slowest touch (rad/s): slower, the demonstrations outgrow an evaluation's time cap.
MIN_TOUCH_RATE = 0.05
# The baseline's grips: how far past the ball's surface the hand closes the gripper (m).
BASELINE_SQUEEZES = (0.002, 0.004, 0.006, 0.008)
# A soft core takes longer to reach the felt grip: the operator may wait for it (MAX_WAIT).
DURATION_RANGE = (PICK_PLACE_DURATION_RANGE[0], PICK_PLACE_DURATION_RANGE[1] + ScriptedGraspOperator.MAX_WAIT)


def member_spec(core: str) -> ObjectSpec:
    return ObjectSpec(f"ball_{core}", "sphere", DIAMETER, MASS, CORES[core], friction=FRICTION, crush_force=CRUSH_FORCE)


def register_members() -> tuple[str, ...]:
    """Adds the five balls to the object table (idempotent); returns their names."""
    for core in CORES:
        register_object(member_spec(core), COLOR)
    return MEMBERS


register_members()


def check_member(object_name: str) -> None:
    if object_name not in MEMBERS:
        raise ValueError(f"grip_by_feel's objects are {', '.join(MEMBERS)}, got {object_name!r}")


def make_grip_by_feel_plan(
    object_name: str,
    seed: int,
    home,
    *,
    grasp_opening: str = "fitted",
    stand_offset=(0.0, 0.0),
    nudge=None,
    touch_rate: float = 0.0,
) -> GraspPlan:
    """The pick-and-place demonstration of ``seed`` (the same poses, timing and path as the
    paper's task, a nudge followed as there), closed gently until the hand feels a firm grip, on
    every core alike. With a ``touch_rate`` (rad/s) the hand slows to it from just outside the
    ball's surface to just inside (:data:`TOUCH_GAPS`), as a person touches first and then
    squeezes, and goes on at CLOSE_RATE if no grip is felt by then."""
    check_member(object_name)
    check_touch_rate(touch_rate)
    plan = make_pick_place_plan(
        object_name, seed, home, grasp_opening=grasp_opening, stand_offset=stand_offset, nudge=nudge
    )
    rng = np.random.default_rng([seed, 7])  # apart from the pick-and-place plan's draws
    (grasp,) = plan.grasps
    grasp = dc.replace(grasp, grip_torque=float(rng.uniform(*GRIP_TORQUE)), close_rate=CLOSE_RATE)
    if touch_rate > 0.0:
        outside, inside = TOUCH_GAPS
        touch_from, touch_to = gripper_angle_for_gap(DIAMETER + outside), gripper_angle_for_gap(DIAMETER - inside)
        grasp = dc.replace(grasp, touch_rate=float(touch_rate), touch_from=touch_from, touch_to=touch_to)
    return dc.replace(plan, grasps=(grasp,))


def check_touch_rate(touch_rate: float, error: type[Exception] = ValueError) -> None:
    """A gentle touch closes slower than CLOSE_RATE, but not below MIN_TOUCH_RATE (0: no touch)."""
    if touch_rate != 0.0 and not (np.isfinite(touch_rate) and MIN_TOUCH_RATE <= touch_rate < CLOSE_RATE):
        raise error(
            f"the touch rate must be in [{MIN_TOUCH_RATE}, {CLOSE_RATE}) rad/s, or 0 (no gentle touch); got {touch_rate}"
        )


def make_fixed_angle_plan(object_name: str, seed: int, home, squeeze: float) -> GraspPlan:
    """The baseline: the same demonstration, but the hand closes the gripper to one angle,
    ``squeeze`` (m) narrower than the ball, whatever it feels, as an angle-only grip does."""
    check_member(object_name)
    plan = make_pick_place_plan(object_name, seed, home)
    (grasp,) = plan.grasps
    # A grip torque it never reaches never ends the closing: the command stops at close_to.
    target = gripper_angle_for_gap(DIAMETER - squeeze)
    return dc.replace(plan, grasps=(dc.replace(grasp, grip_torque=np.inf, close_to=target),))


def grip_by_feel_scene(object_name: str, pose: RigidTransform | None = None, **kwargs):
    check_member(object_name)
    return pick_place_scene(object_name, pose, **kwargs)


def squeeze_forces(gripper_contact_torques: np.ndarray) -> np.ndarray:
    """The squeeze between the pads (N) from the simulator's contact torque on the gripper's
    motor (N·m): both fingers push back on it through GRIPPER_RADIUS metres per radian."""
    return np.maximum(np.asarray(gripper_contact_torques, dtype=float), 0.0) / (2.0 * GRIPPER_RADIUS)


def sustained_peak(values: np.ndarray, samples: int) -> float:
    """The largest value held for ``samples`` samples in a row (the peak of the running minimum)."""
    values = np.asarray(values, dtype=float)
    if len(values) < samples:
        return 0.0
    windows = np.lib.stride_tricks.sliding_window_view(values, samples)
    return float(windows.min(axis=1).max())


def peak_squeeze(times, gripper_contact_torques) -> float:
    """The largest squeeze between the pads (N) held for CRUSH_HOLD s, from the gripper's contact
    torques sampled at ``times``: what the crush judge compares with the crush limit."""
    times = np.asarray(times, dtype=float)
    period = float(np.median(np.diff(times))) if len(times) > 1 else 0.01
    return sustained_peak(squeeze_forces(gripper_contact_torques), max(1, int(round(CRUSH_HOLD / period))))


@dc.dataclass
class GripStageResult:
    pick: bool
    move: bool
    place: bool
    intact: bool

    def as_dict(self) -> dict[str, bool]:
        return dc.asdict(self)


def judge_grip_by_feel(spec: ObjectSpec, times, object_positions, gripper_contact_torques) -> GripStageResult:
    """Pick, move and place as the paper's task judges them, and intact: the pads' squeeze never
    held above the ball's crush limit for CRUSH_HOLD s. A crushed ball fails every stage: the
    trial has broken what it was to carry."""
    stages = judge_pick_place(spec, times, object_positions)
    if peak_squeeze(times, gripper_contact_torques) > spec.crush_force:
        return GripStageResult(False, False, False, False)
    return GripStageResult(stages.pick, stages.move, stages.place, True)
