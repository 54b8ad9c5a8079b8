"""A scripted operator that grasps by feel: the arm follows a plan, the gripper closes until the
hand feels the grip through the leader.

Shared by the tasks: a :class:`GraspPlan` is the arm's joint plan plus the grasps in it.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from biact_drake.core.config import NUM_JOINTS
from biact_drake.station.operator import WaypointPlan, minimum_jerk

TOUCH_RAMP = 0.15  # rad: a gentle touch's speed-up back to the closing rate


@dc.dataclass(frozen=True)
class Grasp:
    """One grasp in a plan: when to close and open the gripper, and how it should feel."""

    close_start: float  # s: the gripper starts closing
    close_end: float  # s: the arm moves on here, or as soon after as the grip is felt
    open_start: float  # s: the gripper starts opening
    open_duration: float  # s
    gripper_open: float  # rad: the gripper's angle before and after the grasp
    close_rate: float  # rad/s while closing
    grip_torque: float  # N·m felt on the leader's gripper that ends the closing (inf: none does)
    # rad: the closing stops here whatever is felt (an angle-only grip; 0: fully closed)
    close_to: float = 0.0
    # A gentle first touch: between these two gripper angles (rad; touch_from > touch_to) the
    # closing slows to touch_rate (rad/s; 0: none), then speeds up to close_rate again over the
    # next TOUCH_RAMP rad (a sudden speed-up is felt as a grip: the fingers' inertia).
    touch_rate: float = 0.0
    touch_from: float = 0.0
    touch_to: float = 0.0

    @property
    def end(self) -> float:
        return self.open_start + self.open_duration

    @property
    def touch_seconds(self) -> float:
        """How long the gentle touch's span takes at its rate (s): the operator waits that much
        longer for a grip (the span's time at close_rate is left in as margin)."""
        span = self.touch_from - self.touch_to + TOUCH_RAMP
        return span / self.touch_rate if self.touch_rate > 0.0 else 0.0

    def rate_at(self, command: float) -> float:
        """The closing rate (rad/s) at gripper command ``command`` (before easing in)."""
        if self.touch_rate <= 0.0 or command > self.touch_from:
            return self.close_rate
        past = min(1.0, max(0.0, self.touch_to - command) / TOUCH_RAMP)
        return self.touch_rate + past * (self.close_rate - self.touch_rate)


@dc.dataclass(frozen=True)
class GraspPlan:
    """One demonstration's script: the arm's joint plan (all five joints; outside the grasps the
    gripper column is followed as planned) and its grasps, in time order."""

    arm: WaypointPlan
    grasps: tuple[Grasp, ...]
    duration: float
    object_name: str = ""
    object_pose: RigidTransform | None = None  # where the object starts (jittered)
    stand_xy: np.ndarray | None = None  # where its stand is (world x, y); None: the task's own place


class ScriptedGraspOperator(LeafSystem):
    """A scripted operator, updated at 100 Hz, that grasps by feel.

    The arm joints follow the plan. In each grasp the gripper closes at ``close_rate`` (eased in
    over ``EASE_IN`` s) from ``close_start`` until the closing torque the hand feels on the
    leader's gripper, smoothed over ``FEEL_TIME_CONSTANT`` s as a hand would, reaches
    ``grip_torque``; it then holds that grip until ``open_start`` and opens again. A grasp with a
    gentle touch closes more slowly over its touch span (:meth:`Grasp.rate_at`). If a grip is
    not felt by ``close_end`` the operator waits for it (up to ``MAX_WAIT`` in all, plus the time
    the gentle touches take) before moving on: the plan's clock pauses, so a demonstration can run
    a little longer than its plan.

    .. pydrake_system::

        name: ScriptedGraspOperator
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

    def __init__(self, plan: GraspPlan, period: float = 0.01):
        super().__init__()
        self.plan = plan
        self._period = period
        self._max_wait = self.MAX_WAIT + sum(grasp.touch_seconds for grasp in plan.grasps)
        self._target = self.DeclareDiscreteState(np.concatenate(plan.arm.target(0.0)))
        # [grasp index (-1: none yet), gripper command, 1 once the grip is felt, gripper angle
        #  when the opening began, smoothed closing torque felt, seconds waited for grips]
        self._grip = self.DeclareDiscreteState(np.array([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
        self.hand_torque_input = self.DeclareVectorInputPort("hand_torque", NUM_JOINTS)
        self.DeclareStateOutputPort("hand_target", self._target)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def finished(self, context) -> bool:
        """The plan (with any waiting) has run to its end."""
        return context.get_time() - context.get_discrete_state(self._grip).value()[5] >= self.plan.duration

    def _grasp_at(self, t: float) -> int:
        for k, grasp in enumerate(self.plan.grasps):
            if grasp.close_start <= t < grasp.end:
                return k
        return -1

    def _update(self, context, discrete_state):
        plan, h = self.plan, self._period
        grip = discrete_state.get_mutable_value(self._grip)
        index, command, felt, opened_from, feeling, waited = grip
        t = context.get_time() + 0.5 * h - waited  # plan time; the held target is mid-period
        current = int(index)
        if current >= 0:
            grasp = plan.grasps[current]
            waits = np.isfinite(grasp.grip_torque)  # an angle-only grip feels for nothing
            if waits and not felt and grasp.close_end <= t < grasp.open_start and waited < self._max_wait:
                waited += h
                t -= h
        k = self._grasp_at(t)
        if k != current and k >= 0:  # a new grasp begins: open, nothing felt yet
            index, command, felt, opened_from, feeling = k, plan.grasps[k].gripper_open, 0.0, 0.0, 0.0
        position, rate = plan.arm.target(t)
        if k >= 0:
            grasp = plan.grasps[k]
            if t < grasp.open_start:
                closing_torque = -self.hand_torque_input.Eval(context)[-1]
                feeling += (closing_torque - feeling) * h / self.FEEL_TIME_CONSTANT
                # While the fingers speed up the hand feels their inertia, not the object:
                # judge the feel once they close at a steady rate.
                if not felt and t > grasp.close_start + self.EASE_IN and feeling >= grasp.grip_torque:
                    felt = 1.0
                ease = min(1.0, (t - grasp.close_start) / self.EASE_IN)
                closing_rate = 0.0 if felt else grasp.rate_at(command) * ease
                command = max(command - closing_rate * h, grasp.close_to)
                opened_from = command
                position[-1], rate[-1] = command, -closing_rate
            else:
                blend, blend_rate = minimum_jerk((t - grasp.open_start) / grasp.open_duration)
                span = grasp.gripper_open - opened_from
                position[-1], rate[-1] = opened_from + blend * span, blend_rate * span / grasp.open_duration
        grip[:] = (index, command, felt, opened_from, feeling, waited)
        discrete_state.get_mutable_value(self._target)[:] = np.concatenate([position, rate])
