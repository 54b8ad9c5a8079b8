"""How a policy drives the follower in autonomous mode: :class:`ExecutionConfig`.

Every field has a documented default; a YAML file states only what differs (see
:mod:`biact_drake.core.config`).
"""

import dataclasses as dc

from biact_drake.core.config import EXECUTION_MODES, ConfigError, Validated, check_number, check_scalar

__all__ = [
    "CHUNK_BOUNDARIES",
    "COMMAND_HOLDS",
    "EXECUTION_MODES",
    "FORCE_CHANNELS",
    "MIN_ENSEMBLE_RATE",
    "ExecutionConfig",
]

COMMAND_HOLDS = ("foh", "zoh")
CHUNK_BOUNDARIES = ("next", "hold")
FORCE_CHANNELS = ("all", "gripper", "none")
# The lowest ensembling rate: at −1 the newest chunk is all but alone (e^1 times the one before it).
MIN_ENSEMBLE_RATE = -1.0


@dc.dataclass
class ExecutionConfig(Validated):
    """How a Bi-ACT policy drives the follower in autonomous mode (DESIGN "Autonomous mode")."""

    # "chunk" (the Bi-ACT paper): query every `execute_steps` policy steps and execute that many
    # commands of the chunk, one per step. "ensemble" (ACT): query every step and average the
    # overlapping chunks with weights exp(−ensemble_rate·i), i = 0 the oldest (ACT's 0.01; 0 weighs
    # all alike; a negative rate weighs the newer chunks more, reacting sooner).
    mode: str = "chunk"
    # Chunk mode: commands executed per query; 0 means the whole chunk (k, the paper).
    execute_steps: int = 0
    ensemble_rate: float = 0.01
    # What the 1 kHz controller sees between two 100 Hz commands. "foh" (default): θ and τ move
    # linearly toward the next command (the chunk's next entry, or the ensemble's current guess
    # of it) and ω is that line's slope, so the reference is continuous, as the leader the policy
    # learned from was. "zoh": each command is held for the whole period, as predicted (its ω
    # included); the follower then sees a 100 Hz staircase.
    hold: str = "foh"
    # Chunk mode, first-order hold: what the ramp does at the last entry of a chunk, where the chunk
    # holds no command for the step the ramp arrives at. "next" (default): the next chunk is
    # queried one step early, at that last step, and the ramp goes on to its entry for the next
    # step, so the reference stays continuous. "hold": the ramp holds the last entry for one period
    # and the next chunk, queried a step later, starts from its entry 1 (the behaviour before
    # 0.2; docs/design.md measures both).
    chunk_boundary: str = "next"
    # Which joints' force channel follows the command's τ: "all" (Bi-ACT's four-channel control),
    # "gripper" (the grip force only; the arm's joints run position and velocity control), or
    # "none" (the "w/o force" ablation, Kf = 0). A w/o-force policy, which predicts no τ, always
    # runs with "none".
    force_channel: str = "all"
    # Policy steps per second: the rate the demonstrations were recorded at.
    rate_hz: float = 100.0
    # Safety: a command beyond the joint limits by more than position_margin (rad, motor side),
    # faster than the joints' velocity limit by more than velocity_margin (rad/s), stronger than
    # the controller's torque limit (K_tn · I_max) by more than torque_margin (N·m), or not finite,
    # is never sent: the last safe command is held instead. A safe command is clamped to the
    # limits themselves, and its θ moves at most the velocity limit × the policy period from the
    # last command, so nothing beyond a limit reaches the controller, the hold's ramp included (a
    # network's request for the gripper 0.1 rad past its open stop is the stop, not a frozen arm;
    # the demonstrations' own operator closed the drawer task's gripper at up to 12 rad/s, the
    # motor's limit is 4.8).
    position_margin: float = 0.25
    velocity_margin: float = 10.0
    torque_margin: float = 1.0
    # s: a policy whose every command is unsafe (held) for this long in a row is broken, no longer a
    # policy: it is stopped (its last safe command held) and the trial ends, with the reason recorded.
    unsafe_stop_s: float = 1.0
    # s after the start at which the policy stops, as an operator pressing stop would: from then
    # on it is not queried and the last command is held (θ and τ kept, ω = 0) while the
    # simulation goes on. None: it commands until the run ends. ACT itself has no "done": a
    # policy run past its demonstrations' length goes on moving, and may take back what it
    # placed; stopping at the task's longest demonstration is ACT's own evaluation protocol
    # (episodes as long as the demonstrations).
    stop_after_s: float | None = None
    # A policy with a done head (PolicyConfig.done_seconds > 0) stops itself the same way once its
    # probability that the task is done (executed like its actions: step by step from the chunk,
    # or ensembled) has stayed at or above done_threshold for done_confirm_s. False: it runs on,
    # as ACT does. Policies without a done head are not affected.
    stop_when_done: bool = True
    done_threshold: float = 0.5
    done_confirm_s: float = 0.2
    # The done probability counts only once some follower joint has moved at least this far (rad,
    # motor side) from where it stood at the first policy step: a task is not done before the
    # policy has acted on it. Without it a head that cannot tell the first frame from the last
    # (at the drawer's start the drawer is shut and the arm at home, as at its end) ends the trial
    # before the arm moves. 0: the probability counts from the first step.
    done_after_motion_rad: float = 0.2

    def validate(self):
        if self.mode not in EXECUTION_MODES:
            raise ConfigError(f"execution.mode must be one of {EXECUTION_MODES}, got {self.mode!r}")
        if self.force_channel not in FORCE_CHANNELS:
            raise ConfigError(f"execution.force_channel must be one of {FORCE_CHANNELS}, got {self.force_channel!r}")
        if self.hold not in COMMAND_HOLDS:
            raise ConfigError(f"execution.hold must be one of {COMMAND_HOLDS}, got {self.hold!r}")
        if self.chunk_boundary not in CHUNK_BOUNDARIES:
            raise ConfigError(
                f"execution.chunk_boundary must be one of {CHUNK_BOUNDARIES}, got {self.chunk_boundary!r}"
            )
        if not isinstance(self.execute_steps, int) or isinstance(self.execute_steps, bool) or self.execute_steps < 0:
            raise ConfigError(f"execution.execute_steps must be an integer >= 0, got {self.execute_steps!r}")
        # The ensembler also checks, with the policy's chunk size, that the weights stay finite.
        check_number("execution.ensemble_rate", self.ensemble_rate, low=MIN_ENSEMBLE_RATE)
        check_scalar("execution.rate_hz", self.rate_hz, positive=True)
        check_scalar("execution.position_margin", self.position_margin, nonnegative=True)
        check_scalar("execution.velocity_margin", self.velocity_margin, nonnegative=True)
        check_scalar("execution.torque_margin", self.torque_margin, nonnegative=True)
        check_scalar("execution.unsafe_stop_s", self.unsafe_stop_s, positive=True)
        if self.stop_after_s is not None:
            check_scalar("execution.stop_after_s", self.stop_after_s, positive=True)
        if not isinstance(self.stop_when_done, bool):
            raise ConfigError(f"execution.stop_when_done must be true or false, got {self.stop_when_done!r}")
        check_number("execution.done_threshold", self.done_threshold, low=0.0, high=1.0, low_open=True)
        check_scalar("execution.done_confirm_s", self.done_confirm_s, nonnegative=True)
        check_scalar("execution.done_after_motion_rad", self.done_after_motion_rad, nonnegative=True)
