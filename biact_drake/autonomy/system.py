"""The Bi-ACT policy as a Drake system: it replaces the leader and commands the follower at 100 Hz.

Diagram (names as added by :func:`biact_drake.autonomy.station.AddPolicy`)::

    follower_state_filtered (15) ──┐
    gripper_image, overhead_image ─┴─► policy (100 Hz) ─command_step─► command_hold (1 kHz, C++) ─leader_command─► controller
                                             └───────command (zoh)──────────────────────────────────────────────►

The policy is anything with ``chunk_size`` (k), ``action_dim`` (D: 15 for Bi-ACT, 10 without
force) and ``predict(follower_state, images) -> (k, D)`` in physical units, e.g. an
:class:`~biact_drake.policy.inference.ActPolicy`. A policy whose chunks depend on the step rather
than on what it sees (the oracle, :class:`~biact_drake.autonomy.oracle.ReplayPolicy`) has
``predict_at(step, follower_state, images)`` instead; the system passes it the policy step. A
policy with ``predicts_done`` true also has ``predict_with_done(follower_state, images) -> ((k, D),
(k,))``, its chunk and, per chunk step, the probability that the task is done then; the system
executes that probability with the actions (a column of the chunk, ensembled alike) and stops the
policy once it stays high (``ExecutionConfig.stop_when_done``).

All work happens in one periodic unrestricted update at the policy rate: query (rendering the
images only then), execute a chunk or ensemble, check the command, and set the hold. Everything
that changes lives in the context (the chunk or the ensembler's sums, the last command, the
counters), so a context can be cloned, reset and reused for the next trial.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from biact_drake.autonomy.command import CommandLimits, held
from biact_drake.autonomy.config import ExecutionConfig
from biact_drake.autonomy.ensembler import TemporalEnsembler, check_rate
from biact_drake.core.config import ARM_STATE_SIZE, CAMERA_NAMES, NUM_JOINTS
from biact_drake.station.cameras import rgb_array

_log = logging.getLogger(__name__)

# The counters of a run, in the order of the system's ``counts`` output.
COUNTERS = ("steps", "queries", "renders", "held_steps", "rejected_chunks", "rate_limited_steps")
(
    _STEPS, _QUERIES, _RENDERS, _HELD, _REJECTED, _LIMITED,
    _CHUNK_INDEX, _WARNED, _DONE_RUN, _DONE_STEP, _ARMED_STEP, _UNSAFE_RUN, _BROKEN_STEP,
) = range(13)  # fmt: skip


class PolicyError(RuntimeError):
    """The policy failed (raised, or returned a chunk of the wrong shape) during a simulation."""


class BiActPolicySystem(LeafSystem):
    """A policy replacing the leader: follower state + camera images → the leader command, at 100 Hz.

    .. pydrake_system::

        name: BiActPolicySystem
        input_ports:
        - follower_state
        - gripper_image
        - overhead_image
        output_ports:
        - command
        - command_step
        - counts

    ``follower_state`` is the follower's [θ, ω̂, τ̂] as the policy was trained on it (τ̂ through the
    recorder's low-pass); one ``<camera>_image`` (``ImageRgba8U``) per camera the policy uses,
    evaluated only in the updates that query. ``command`` is the leader command [θ, ω, τ] (15) of
    the current period: with the zero-order hold, what the controller follows; with the
    first-order hold, where the hold's ramp arrives at the next update, while ``command_step`` is
    the ramp's increment per control period (see :func:`AddCommandHold`). A w/o-force policy
    (D = 10) commands τ = 0. ``counts`` holds :data:`COUNTERS`.

    With ``execution.stop_after_s`` set, the updates from that time on neither query nor execute:
    they hold the last command (θ and τ kept, ω = 0), as if an operator had pressed stop. A policy
    that predicts done stops the same way once the executed done probability has stayed at or
    above ``execution.done_threshold`` for ``execution.done_confirm_s`` (:meth:`done_time` says when),
    counting only from the step at which some follower joint has first moved
    ``execution.done_after_motion_rad`` from where it stood at the first step (:meth:`armed_time`).

    Safety: a command that is not finite or lies outside ``limits`` never leaves the system; the
    last safe command is held (θ and τ kept, ω = 0), the step is counted in ``held_steps``, and
    the first such step of a run is logged as a warning. A chunk with a non-finite entry anywhere
    comes from a broken network: it is rejected whole in either mode (``rejected_chunks``; it never
    enters the ensembler, and chunk mode executes none of its rows), and the step holds. A safe
    command is clamped to the limits, and its θ moves at most the joints' velocity limit × the
    policy period from the last command (``rate_limited_steps`` counts the steps this bound cut),
    so the first-order hold's ramp, whose slope is the command's ω, never exceeds the velocity
    limit either. A policy that is held for ``execution.unsafe_stop_s`` in a row is stopped for
    good as a broken one (:meth:`broken_time` says when), holding its last safe command.
    """

    def __init__(
        self,
        policy,
        execution: ExecutionConfig,
        *,
        initial_command: np.ndarray,
        limits: CommandLimits,
        control_period: float,
        cameras: Sequence[str] | None = None,
        name: str = "policy",
    ):
        super().__init__()
        execution.validate()
        self.set_name(name)
        self.policy = policy
        self.execution = execution
        self.chunk_size = int(policy.chunk_size)
        self.action_dim = int(policy.action_dim)
        if self.action_dim not in (2 * NUM_JOINTS, ARM_STATE_SIZE):
            raise ValueError(f"a policy's action_dim must be 15 ([θ, ω, τ]) or 10 ([θ, ω]), got {self.action_dim}")
        if execution.execute_steps > self.chunk_size:
            raise ValueError(
                f"execution.execute_steps {execution.execute_steps} exceeds the chunk size {self.chunk_size}"
            )
        self.execute_steps = execution.execute_steps or self.chunk_size
        if execution.mode == "ensemble":
            check_rate(self.chunk_size, execution.ensemble_rate)  # refused now, not at the first query
        self.period = 1.0 / execution.rate_hz
        ratio = self.period / control_period
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"the policy period {self.period} s must be a whole multiple of the control period")
        self.control_steps = round(ratio)
        # The first policy step that is not executed (None: none is skipped).
        self.stop_step = None if execution.stop_after_s is None else round(execution.stop_after_s * execution.rate_hz)
        self.limits = limits
        initial_command = np.asarray(initial_command, dtype=float)
        if not self._safe(initial_command):
            raise ValueError("the initial command is outside the command limits")
        self.camera_names = tuple(cameras if cameras is not None else getattr(policy, "cameras", CAMERA_NAMES))
        self._policy_name = getattr(policy, "name", type(policy).__name__)
        self._predict_at = getattr(policy, "predict_at", None)
        # Whether the done probability is executed and stops the policy; it rides in the chunk as
        # column D, so chunk mode steps through it and the ensembler averages it like an action.
        self.stops_when_done = bool(
            execution.stop_when_done and self._predict_at is None and getattr(policy, "predicts_done", False)
        )
        self.done_confirm_steps = max(1, round(execution.done_confirm_s * execution.rate_hz))

        k, width = self.chunk_size, self._chunk_width
        self._command = self.DeclareDiscreteState(initial_command)
        self._step = self.DeclareDiscreteState(np.zeros(ARM_STATE_SIZE))
        # Chunk mode: the chunk being executed. Ensemble mode: the ensembler's running sums.
        self._chunk = self.DeclareDiscreteState(np.zeros(k * width))
        self._covered = self.DeclareDiscreteState(np.zeros(k))  # ensemble mode: the ensembler's counts
        counters = np.zeros(_BROKEN_STEP + 1)
        counters[_CHUNK_INDEX] = self.execute_steps  # the first update queries
        counters[_DONE_STEP] = -1  # the step at which the policy declared the task done; -1: not yet
        counters[_ARMED_STEP] = -1  # the first step at which the follower had moved far enough for done
        counters[_BROKEN_STEP] = -1  # the step at which the policy was stopped as broken; -1: never
        # θ may move this far per policy step (rad): the joints' velocity limits × the period.
        self.max_theta_step = limits.clamp_upper[NUM_JOINTS : 2 * NUM_JOINTS] * self.period
        self.broken_steps = max(1, round(execution.unsafe_stop_s * execution.rate_hz))
        # Chunk mode with the first-order hold queries at a chunk's last entry ("next" boundary).
        self.query_early = execution.mode == "chunk" and execution.hold == "foh" and execution.chunk_boundary == "next"
        self._counters = self.DeclareDiscreteState(counters)
        self._start_position = self.DeclareDiscreteState(np.zeros(NUM_JOINTS))  # θ at the first step

        self.follower_state_input = self.DeclareVectorInputPort("follower_state", ARM_STATE_SIZE)
        self.image_inputs = {
            camera: self.DeclareAbstractInputPort(f"{camera}_image", Value(ImageRgba8U()))
            for camera in self.camera_names
        }
        self.command_output = self.DeclareStateOutputPort("command", self._command)
        self.command_step_output = self.DeclareStateOutputPort("command_step", self._step)
        self.counts_output = self.DeclareVectorOutputPort(
            "counts", len(COUNTERS), self._calc_counts, {self.discrete_state_ticket(self._counters)}
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)

    # --- reading a run -------------------------------------------------------------------------

    def counts(self, root_context) -> dict[str, int]:
        """The run's counters (:data:`COUNTERS`) in a diagram context."""
        values = self.GetMyContextFromRoot(root_context).get_discrete_state(self._counters).value()
        return {name: int(values[i]) for i, name in enumerate(COUNTERS)}

    def done_time(self, root_context) -> float | None:
        """When (s) the policy declared the task done and stopped itself, or None."""
        return self._step_time(root_context, _DONE_STEP)

    def armed_time(self, root_context) -> float | None:
        """When (s) the follower had first moved ``execution.done_after_motion_rad`` from its start,
        from which on the done probability counts; None if it never did or nothing predicts done."""
        return self._step_time(root_context, _ARMED_STEP)

    def broken_time(self, root_context) -> float | None:
        """When (s) the policy had been unsafe for ``execution.unsafe_stop_s`` in a row and was
        stopped as broken, or None."""
        return self._step_time(root_context, _BROKEN_STEP)

    def _step_time(self, root_context, counter: int) -> float | None:
        """The time (s) of the policy step a counter holds, or None where it holds -1 (not yet)."""
        step = self.GetMyContextFromRoot(root_context).get_discrete_state(self._counters).value()[counter]
        return None if step < 0 else float(step * self.period)

    @property
    def _chunk_width(self) -> int:
        return self.action_dim + self.stops_when_done

    def _calc_counts(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._counters).value()[: len(COUNTERS)])

    # --- the 100 Hz update -----------------------------------------------------------------------

    def _safe(self, command: np.ndarray) -> bool:
        limits = self.limits
        return bool(
            np.all(np.isfinite(command)) and np.all(command >= limits.lower) and np.all(command <= limits.upper)
        )

    def _query(self, context, step: int) -> np.ndarray:
        images = {camera: rgb_array(port.Eval(context)) for camera, port in self.image_inputs.items()}
        state = np.array(self.follower_state_input.Eval(context))
        time = context.get_time()
        try:
            if self._predict_at is not None:
                chunk = self._predict_at(step, state, images)
            elif self.stops_when_done:
                chunk, done = self.policy.predict_with_done(state, images)
                done = np.asarray(done, dtype=np.float64)
                if done.shape != (self.chunk_size,):
                    raise ValueError(f"its done probabilities have shape {done.shape}, expected ({self.chunk_size},)")
                chunk = np.column_stack([np.asarray(chunk, dtype=np.float64), done])
            else:
                chunk = self.policy.predict(state, images)
        except Exception as error:
            raise PolicyError(
                f"policy {self._policy_name} raised at t = {time:.3f} s (step {step}): {type(error).__name__}: {error}"
            ) from error
        chunk = np.asarray(chunk, dtype=np.float64)
        if chunk.shape != (self.chunk_size, self._chunk_width):
            # The policy's own shape, without the done column the system appended.
            shape = (chunk.shape[0], chunk.shape[1] - 1) if self.stops_when_done else chunk.shape
            raise PolicyError(
                f"policy {self._policy_name} returned a chunk of shape {shape} at t = {time:.3f} s; "
                f"expected ({self.chunk_size}, {self.action_dim})"
            )
        return chunk

    def _as_command(self, action: np.ndarray | None) -> np.ndarray | None:
        """A (D,) action as a 15-d leader command (τ = 0 for a w/o-force policy)."""
        if action is None or self.action_dim == ARM_STATE_SIZE:
            return action
        return np.concatenate([action, np.zeros(NUM_JOINTS)])

    def _update(self, context, state):
        counters = np.array(context.get_discrete_state(self._counters).value())
        step = int(counters[_STEPS])
        k, d = self.chunk_size, self.action_dim
        previous = np.array(context.get_discrete_state(self._command).value())
        chunk = np.array(context.get_discrete_state(self._chunk).value()).reshape(k, self._chunk_width)

        stopped_by_clock = self.stop_step is not None and step >= self.stop_step
        if stopped_by_clock or counters[_DONE_STEP] >= 0 or counters[_BROKEN_STEP] >= 0:
            counters[_STEPS] += 1
            state.get_mutable_discrete_state(self._command).set_value(held(previous))
            state.get_mutable_discrete_state(self._step).set_value(np.zeros(ARM_STATE_SIZE))
            state.get_mutable_discrete_state(self._counters).set_value(counters)
            return

        rejected = False
        if self.execution.mode == "chunk":
            index = int(counters[_CHUNK_INDEX])
            # The chunk is used up: its executed entries are done, or (querying early) it holds no
            # command for the step the ramp arrives at.
            if index >= self.execute_steps or (self.query_early and index + 1 >= k):
                new = self._query(context, step)
                counters[_QUERIES] += 1
                counters[_RENDERS] += bool(self.image_inputs)
                rejected = not np.all(np.isfinite(new))
                if not rejected:
                    chunk, index = new, 0
            if rejected:
                now = following = None
                counters[_CHUNK_INDEX] = self.execute_steps  # query again at the next step
            else:
                now, following = chunk[index], chunk[min(index + 1, k - 1)]
                counters[_CHUNK_INDEX] = index + 1
        else:
            ensembler = TemporalEnsembler(k, self.execution.ensemble_rate)
            ensembler.set_state(chunk, context.get_discrete_state(self._covered).value())
            new = self._query(context, step)
            counters[_QUERIES] += 1
            counters[_RENDERS] += bool(self.image_inputs)
            rejected = not np.all(np.isfinite(new))
            if not rejected:
                ensembler.add(new)
            now = ensembler.peek(0)
            if now is not None:
                ensembler.step()
            following = ensembler.peek(0)
            if rejected:
                now = following = None
            state.get_mutable_discrete_state(self._covered).set_value(ensembler.counts.astype(float))
            chunk = ensembler.sums
        counters[_REJECTED] += rejected

        if self.stops_when_done and counters[_ARMED_STEP] < 0:
            self._arm_done(context, state, counters, step)
        if self.stops_when_done and now is not None and counters[_ARMED_STEP] >= 0:
            # The done probability of this step; stop (from the next step on) once it has stayed high.
            high = bool(now[d] >= self.execution.done_threshold)  # NaN is not high
            counters[_DONE_RUN] = counters[_DONE_RUN] + 1 if high else 0
            if counters[_DONE_RUN] >= self.done_confirm_steps:
                counters[_DONE_STEP] = step
        if self.stops_when_done:
            now = None if now is None else now[:d]
            following = None if following is None else following[:d]
        # With the first-order hold the command is where the ramp arrives at the next update.
        target = self._as_command(following if self.execution.hold == "foh" else now)
        target = self._limited(target, previous, counters, context)
        ramp = (target - previous) / self.control_steps if self.execution.hold == "foh" else np.zeros(ARM_STATE_SIZE)
        counters[_STEPS] += 1
        state.get_mutable_discrete_state(self._command).set_value(target)
        state.get_mutable_discrete_state(self._step).set_value(ramp)
        state.get_mutable_discrete_state(self._chunk).set_value(np.asarray(chunk, dtype=float).ravel())
        state.get_mutable_discrete_state(self._counters).set_value(counters)

    def _limited(self, target: np.ndarray | None, previous: np.ndarray, counters: np.ndarray, context) -> np.ndarray:
        """The command sent for ``target`` (None: the step has no command): within the limits and
        within one period's motion of ``previous``, or the held ``previous`` when unsafe."""
        if target is not None and self._safe(target):
            target = np.clip(target, self.limits.clamp_lower, self.limits.clamp_upper)
            theta = target[:NUM_JOINTS]
            bounded = np.clip(
                theta, previous[:NUM_JOINTS] - self.max_theta_step, previous[:NUM_JOINTS] + self.max_theta_step
            )
            counters[_LIMITED] += bool(np.any(bounded != theta))
            target[:NUM_JOINTS] = bounded
            counters[_UNSAFE_RUN] = 0
            return target
        if not counters[_WARNED]:
            _log.warning(
                "policy %s: an unsafe command at t = %.3f s (non-finite or beyond the limits) was replaced by "
                "the last safe one; later ones are counted in held_steps",
                self._policy_name,
                context.get_time(),
            )
            counters[_WARNED] = 1
        counters[_HELD] += 1
        counters[_UNSAFE_RUN] += 1
        if counters[_UNSAFE_RUN] >= self.broken_steps:
            step = int(counters[_STEPS])
            counters[_BROKEN_STEP] = step
            _log.error(
                "policy %s: unsafe for %.2f s in a row at t = %.3f s: stopped as broken",
                self._policy_name,
                self.execution.unsafe_stop_s,
                context.get_time(),
            )
        return held(previous)

    def _arm_done(self, context, state, counters: np.ndarray, step: int) -> None:
        """Sets ``counters[_ARMED_STEP]`` once the follower has moved far enough from its first pose."""
        position = np.array(self.follower_state_input.Eval(context))[:NUM_JOINTS]
        if step == 0:
            state.get_mutable_discrete_state(self._start_position).set_value(position)
            start = position
        else:
            start = context.get_discrete_state(self._start_position).value()
        if np.max(np.abs(position - start)) >= self.execution.done_after_motion_rad:
            counters[_ARMED_STEP] = step
