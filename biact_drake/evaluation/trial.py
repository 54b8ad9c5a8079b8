"""Evaluating a policy the way the Bi-ACT paper does: trials per object, judged stage by stage.

A trial builds the autonomous station (:func:`biact_drake.autonomy.MakeAutonomousStation`) on the
task's scene with the object where a collection's demonstration of the trial's seed would put it,
lets the policy drive the follower, and judges the stages with the same code as collection
(:func:`biact_drake.tasks.judge_run`) from the simulator's true state. Trial seeds are
:data:`EVAL_SEED_BASE` + 100000·S + j (j = the trial's number within its object), disjoint from
every collection seed (100000·S + i, i < 100000, S < 10000); a checkpoint's own training seeds are
refused outright.

A trial ends at its time cap (1.5 × the task's longest demonstration) or once it is decided: the
object fell off the table, or every stage has succeeded and the follower and the object have been
at rest for a second. ``replay:DIR`` (the oracle) runs one trial per episode of DIR on that
episode's own scene, object pose and seed, for the episode's length.

Many trials run in worker processes (:mod:`biact_drake.evaluation.runs`).
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from biact_drake.autonomy.station import MakeAutonomousStation
from biact_drake.core.config import NUM_JOINTS, load_config
from biact_drake.core.errors import UserError
from biact_drake.data.config import RecorderConfig
from biact_drake.data.episodes import (
    EPISODE_SUFFIX,
    episode_stand_offset,
    episode_trial_perturbations,
    read_episode,
    write_episode,
)
from biact_drake.evaluation.planning import TrialJob
from biact_drake.evaluation.setup import EvalSetup, check_cameras, load_policy
from biact_drake.station.config import CameraConfig
from biact_drake.station.plant import FOLLOWER
from biact_drake.tasks import get_task, judge_run, scene_for
from biact_drake.tasks.objects import scale_object_mass

# A trial's time cap, as a multiple of the task's longest demonstration.
TIME_CAP_FACTOR = 1.5
# "At rest" for deciding a trial early: joint speeds and object speed below these for REST_TIME.
REST_JOINT_SPEED, REST_OBJECT_SPEED, REST_TIME = 0.05, 0.005, 1.0
# How often (simulated seconds) a running trial is judged: to end it early, and for first_success_s.
CHECK_PERIOD = 0.5


@dc.dataclass
class TrialResult:
    index: int
    task: str
    object_name: str
    seed: int
    stages: dict[str, bool]
    duration_s: float
    steps: int  # policy steps
    queries: int
    renders: int
    held_steps: int
    rejected_chunks: int
    max_current_ratio: float  # peak |I_ref| / the driver's current limit
    min_joint_margin_rad: float  # smallest distance to a joint limit (motor side; < 0: beyond it)
    wall_seconds: float
    # The oracle: RMS of the follower's θ against the demonstration's follower, per joint (rad).
    tracking_rms_rad: list[float] | None = None
    episode: str | None = None  # the recorded trial, with --record
    # The first check (every CHECK_PERIOD of simulated time; the oracle only at its end) at which
    # every stage held, or None. A trial with a time here that is not a success was a success
    # once and undone by the policy before the time cap (e.g. a placed object taken away again).
    first_success_s: float | None = None
    # When a policy with a done head declared the task done and stopped itself (s), or None.
    done_s: float | None = None
    # When the follower had moved far enough for the done probability to count
    # (ExecutionConfig.done_after_motion_rad), or None (it never did, or the policy has no done head).
    done_armed_s: float | None = None
    # Why the trial could not be run (a Ray worker lost twice, an exception); None when it ran.
    error: str | None = None
    # Steps whose command's θ step the velocity bound cut (ExecutionConfig's safety; 0 in trials
    # recorded before the bound existed).
    rate_limited_steps: int = 0
    # Why the trial ended before its time cap for a reason other than being decided: the policy
    # was unsafe for ExecutionConfig.unsafe_stop_s in a row and was stopped as broken. None otherwise.
    stop_reason: str | None = None
    # The trial's own plant at its start: its generalized positions, the object's mass and the
    # mass of everything else (kg), as a sweep's perturbation left them (None: an older record).
    start_positions: list[float] | None = None
    object_mass_kg: float | None = None
    other_mass_kg: float | None = None

    @property
    def total(self) -> bool:
        return all(self.stages.values())

    @classmethod
    def failed(cls, job: TrialJob, message: str) -> TrialResult:
        """A trial that could not be run: reported, and left out of the success rates."""
        return cls(job.index, job.task, job.object_name, job.seed, {}, 0.0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, error=message)


def _decided(task, stages: dict, positions: np.ndarray, joint_speeds: np.ndarray, rate: float) -> bool:
    """Nothing can change any more: the object left the table, or it all succeeded and came to rest."""
    if len(positions) and positions[-1, 2] < -0.02:  # below the table top: it fell off
        return True
    if not stages.get("intact", True):  # crushed (grip_by_feel): failed for good
        return True
    rest = int(REST_TIME * rate)
    if not all(stages.values()) or len(positions) <= rest or len(joint_speeds) <= rest:
        return False
    object_speed = np.linalg.norm(np.diff(positions[-rest:], axis=0), axis=1) * rate
    return bool(np.all(object_speed < REST_OBJECT_SPEED) and np.all(np.abs(joint_speeds[-rest:]) < REST_JOINT_SPEED))


def trial_scene(task, job: TrialJob, pose, perturbation):
    """The trial's scene hook and scene forces: the task's, with the object and its stand moved by
    the object offset, the nudge's sliding stand and its path, and the distractors, where the
    perturbation asks for them (unchanged otherwise)."""
    from biact_drake.tasks.disturbances import NudgeForces, combined_forces, nudge_path
    from biact_drake.tasks.pick_place import STAND_XY

    forces = task.scene_forces
    if any(perturbation.object_offset):
        # The stand moves with the object: at its rest height beside the pins, the object would lie
        # in them and be thrown off at the first step.
        pose = RigidTransform(pose.rotation(), pose.translation() + [*perturbation.object_offset, 0.0])
    if perturbation.nudge_mm > 0:
        stand_xy = STAND_XY + np.asarray(perturbation.object_offset, dtype=float)
        path, _, _ = nudge_path(perturbation.nudge_mm / 1000.0, job.seed, stand_xy)
        forces = combined_forces(forces, lambda plant: NudgeForces(plant, path))
    scene = scene_for(
        job.task,
        job.object_name,
        pose=pose,
        stand_offset=perturbation.object_offset,
        movable_stand=perturbation.nudge_mm > 0,
        distractors=perturbation.distractors,
        seed=job.seed,
    )
    return scene, forces


def run_trial(setup: EvalSetup, job: TrialJob, policy=None, *, meshcat=None) -> TrialResult:
    """Runs one trial and judges it; ``policy`` is the loaded checkpoint (None: load it, or a replay).

    With ``meshcat`` the trial is shown there and recorded as a Meshcat animation.
    """
    from biact_drake.autonomy.oracle import ReplayPolicy

    task = get_task(job.task)
    config, execution = setup.config, setup.execution
    demonstration = None
    cameras = setup.cameras
    cutoff = RecorderConfig().force_filter_cutoff_hz
    if setup.is_replay:
        demonstration = read_episode(job.episode, images=False)
        policy = ReplayPolicy.from_episode(demonstration, name=f"replay of {job.episode.name}")
        attrs = demonstration.attrs
        if "force_filter_cutoff_hz" in attrs:
            cutoff = float(attrs["force_filter_cutoff_hz"])
        if cameras is None and attrs.get("camera_config"):
            cameras = load_config(CameraConfig, data=attrs["camera_config"])
        cap = len(demonstration) / float(attrs["record_rate_hz"])
    else:
        policy = policy or load_policy(setup)
        cameras = check_cameras(policy, cameras)
        data = getattr(policy, "training_data", None) or {}
        if data.get("force_filter_cutoff_hz") is not None:
            cutoff = float(data["force_filter_cutoff_hz"])
        if data.get("record_rate_hz") is not None and float(data["record_rate_hz"]) != execution.rate_hz:
            execution = dc.replace(execution, rate_hz=float(data["record_rate_hz"]))
        cap = setup.time_cap or TIME_CAP_FACTOR * task.duration_range[1]
    record = setup.record_dir is not None

    perturbation = setup.perturbation
    if demonstration is not None and any(offset := episode_stand_offset(demonstration.attrs)):
        # The oracle redoes the episode where it was recorded: its stand moved, the object with it.
        moved = [a + b for a, b in zip(perturbation.object_offset, offset, strict=True)]
        perturbation = dc.replace(perturbation, object_offset=moved)
    if demonstration is not None and (nudge_mm := episode_trial_perturbations(demonstration.attrs)[0]) > 0:
        # ... and nudged as it was (the same seed: the same direction and moment).
        if perturbation.nudge_mm > 0:
            raise UserError("the oracle's episode was nudged in its recording: it takes no nudge on top")
        perturbation = dc.replace(perturbation, nudge_mm=nudge_mm)
    pose = task.object_pose(job.object_name, job.seed, config.initial_positions)
    scene, scene_forces = trial_scene(task, job, pose, perturbation)
    builder = DiagramBuilder()
    station = builder.AddNamedSystem(
        "station",
        MakeAutonomousStation(
            config,
            policy=policy,
            execution=execution,
            scene=scene,
            scene_forces=scene_forces,
            cameras=cameras if (record or getattr(policy, "cameras", ())) else None,
            force_filter_cutoff_hz=cutoff,
            perturbation=perturbation,
            meshcat=meshcat,
            # The colour perturbation paints the trial's object, never a distractor.
            painted_models=[job.object_name],
        ),
    )
    rate = execution.rate_hz
    judge_log = LogVectorOutput(station.GetOutputPort("plant_state"), builder, 1.0 / rate)
    # The pads' squeeze, for a task whose judge reads it (grip_by_feel's crush limit).
    contact_log = (
        LogVectorOutput(station.GetOutputPort("follower_contact_torque"), builder, 1.0 / rate)
        if task.judges_grip
        else None
    )
    fine_logs = {
        name: LogVectorOutput(station.GetOutputPort(name), builder, config.control_period)
        for name in ("current", "plant_state")
    }
    follower_log = LogVectorOutput(station.GetOutputPort("follower_state_filtered"), builder, 1.0 / rate)
    recorder = None
    if record:
        from biact_drake.data.recorder import AddEpisodeRecorder

        recorder = AddEpisodeRecorder(
            builder,
            station,
            config,
            RecorderConfig(record_rate_hz=rate, force_filter_cutoff_hz=cutoff),
            cameras=cameras,
            states={
                "follower": station.GetOutputPort("follower_state_filtered"),
                "leader": station.GetOutputPort("leader_command"),
            },
            extra_attrs={
                "station_mode": "autonomous",
                "policy": getattr(policy, "name", type(policy).__name__),
                "execution_config": yaml_dump_typed(execution),
            },
        )
    diagram = builder.Build()
    simulator = Simulator(diagram)
    if perturbation.object_mass_scale != 1.0:
        scale_object_mass(
            station.GetSubsystemByName("plant"),
            simulator.get_mutable_context(),
            job.object_name,
            perturbation.object_mass_scale,
        )
    visualizer = None
    if meshcat is not None:
        from biact_drake.station.builders import VISUALIZER

        visualizer = station.GetSubsystemByName(VISUALIZER)
        visualizer.StartRecording()
    simulator.Initialize()
    context = simulator.get_context()
    plant = station.GetSubsystemByName("plant")
    follower = _follower_joints(plant)
    start_positions, object_mass, other_mass = _start_state(plant, context, job.object_name)
    start = time.perf_counter()
    t = 0.0
    first_success = None
    policy_system = station.GetSubsystemByName("policy")
    stop_reason = None

    def judge(states: np.ndarray):
        """The task's judge on the run so far (its plant states on the judge's grid)."""
        contact_torques = None if contact_log is None else contact_log.FindLog(context).data().T
        return judge_run(
            task, job.object_name, station, context, judge_log.FindLog(context).sample_times(), states, contact_torques
        )

    while t < cap - 1e-9:
        t = min(cap, t + CHECK_PERIOD)
        simulator.AdvanceTo(t)
        broken = policy_system.broken_time(context)
        if broken is not None:
            stop_reason = (
                f"the policy's commands were unsafe (non-finite or beyond the limits) for "
                f"{execution.unsafe_stop_s:g} s in a row at {broken:.2f} s: stopped as broken"
            )
            break
        if demonstration is not None:
            continue  # the oracle redoes the whole demonstration
        states = judge_log.FindLog(context).data().T
        stages, positions = judge(states)
        if first_success is None and all(stages.values()):
            first_success = t
        speeds = follower.motor_velocities(states[:, plant.num_positions() :])  # the gripper in rad/s too
        if _decided(task, stages, positions, speeds, rate):
            break
    wall = time.perf_counter() - start
    if visualizer is not None:
        visualizer.StopRecording()
        visualizer.PublishRecording()

    stages, _ = judge(judge_log.FindLog(context).data().T)
    if first_success is None and all(stages.values()):
        first_success = float(context.get_time())
    counts = policy_system.counts(context)
    currents = fine_logs["current"].FindLog(context).data()
    q = fine_logs["plant_state"].FindLog(context).data().T[:, : plant.num_positions()]
    lower, upper, _ = follower.motor_limits(plant)
    motor = follower.motor_positions(q)
    margin = float(np.min(np.minimum(motor - lower, upper - motor)))
    tracking = None
    if demonstration is not None:
        followed = follower_log.FindLog(context).data().T
        n = min(len(followed), len(demonstration))
        error = followed[:n, :NUM_JOINTS] - demonstration.follower[:n, :NUM_JOINTS]
        tracking = np.sqrt(np.mean(error**2, axis=0)).tolist()
    duration = float(context.get_time())
    episode_path = None
    if recorder is not None:
        attrs = {
            "task": job.task,
            "object": job.object_name,
            "seed": job.seed,
            "duration_s": duration,
            "held_steps": counts["held_steps"],
            # The scene's perturbations (an object offset moves the stand; a nudge slides it; the
            # distractors lie where the seed puts them), for replay to rebuild the scene.
            "stand_offset": [float(v) for v in perturbation.object_offset],
            "nudge_mm": float(perturbation.nudge_mm),
            "distractors": int(perturbation.distractors),
            **{f"success_{stage}": ok for stage, ok in stages.items()},
        }
        setup.record_dir.mkdir(parents=True, exist_ok=True)
        episode_path = str(
            write_episode(
                setup.record_dir / f"trial_{job.index:03d}_{job.object_name}{EPISODE_SUFFIX}", recorder.episode(attrs)
            )
        )
    return TrialResult(
        index=job.index,
        task=job.task,
        object_name=job.object_name,
        seed=job.seed,
        stages=stages,
        duration_s=duration,
        steps=counts["steps"],
        queries=counts["queries"],
        renders=counts["renders"],
        held_steps=counts["held_steps"],
        rejected_chunks=counts["rejected_chunks"],
        max_current_ratio=float(np.abs(currents).max() / config.motor.current_limit),
        min_joint_margin_rad=margin,
        wall_seconds=wall,
        tracking_rms_rad=tracking,
        episode=episode_path,
        first_success_s=first_success,
        done_s=policy_system.done_time(context),
        done_armed_s=policy_system.armed_time(context),
        rate_limited_steps=counts["rate_limited_steps"],
        stop_reason=stop_reason,
        start_positions=start_positions,
        object_mass_kg=object_mass,
        other_mass_kg=other_mass,
    )


def _start_state(plant, root_context, object_name: str) -> tuple[list[float], float, float]:
    """The plant's positions, the object's mass and the other bodies' mass in a trial's context."""
    context = plant.GetMyContextFromRoot(root_context)
    instance = plant.GetModelInstanceByName(object_name)
    object_mass = other_mass = 0.0
    for body in (plant.get_body(BodyIndex(i)) for i in range(1, plant.num_bodies())):  # 0: the world
        mass = body.get_mass(context)
        if body.model_instance() == instance:
            object_mass += mass
        else:
            other_mass += mass
    return plant.GetPositions(context).tolist(), object_mass, other_mass


def _follower_joints(plant):
    from biact_drake.station.arm import ArmJoints

    return ArmJoints.of(plant, plant.GetModelInstanceByName(FOLLOWER))
