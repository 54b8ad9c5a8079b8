"""The bilateral teleoperation station: one plant, two arms, their motors, observers, controller.

Diagram (names as added to the builder):

    operator ─hand_target─► hand ─applied_generalized_force─► plant ◄─actuation─ motors
                             ▲                                  │                       ▲
                             └────────── plant_state ───────────┤                       │ current
                                                                ▼                       │
                                     observer (encoders, ω̂, DOB, RFOB) ─estimates─► controller
                                         ▲                                              │
                                         └──────────────── current ─────────────────────┘

Everything on the 1 kHz path steps in C++: the observer's and controller's math is written once
in Python (observers.py, bilateral.py) and compiled into Drake primitives (discrete AffineSystems,
MatrixGain, Saturation, ...), because a Python system anywhere in the diagram costs ≈ 15 µs per
step, and each small numpy call in an update 1-3 µs, against a 160 µs plant.

The leader (model instance "leader") and the follower ("follower") are two copies of
models/omx_arm.sdf on one table. The leader touches nothing: its geometry is filtered out of
contact, as the real leader moves in free air in front of the operator.
"""

from __future__ import annotations

import dataclasses as dc
from collections.abc import Callable, Sequence

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import Diagram, DiagramBuilder, OutputPort, System
from pydrake.systems.primitives import Adder, MatrixGain, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from biact_drake.arm import ArmJoints
from biact_drake.bilateral import BilateralController
from biact_drake.config import (
    ARM_STATE_SIZE,
    NUM_JOINTS,
    CameraConfig,
    ControllerConfig,
    ExecutionConfig,
    PerturbationConfig,
    RecorderConfig,
    StationConfig,
)
from biact_drake.motor import MotorModel, apply_viscous_friction
from biact_drake.observers import ARM_MODEL, AddForceFilter, ArmObserver
from biact_drake.operator import MakeScriptedOperator, OperatorHand, WaypointPlan
from biact_drake.resources import add_models_package, model_url

LEADER, FOLLOWER = "leader", "follower"
VISUALIZER = "meshcat_visualizer"
ARM_ROLES = (LEADER, FOLLOWER)

# Adds task objects to the follower's side of the table: scene(plant, parser).
SceneHook = Callable[[MultibodyPlant, Parser], None]


def PopulateStationModels(
    plant: MultibodyPlant,
    parser: Parser,
    config: StationConfig,
    scene: SceneHook | None = None,
    roles: Sequence[str] = ARM_ROLES,
):
    """Adds the table, the arms of ``roles`` (welded at their bases) and the scene to an unfinalized plant.

    Returns {role: instance}. Teleoperation has both arms; autonomous mode only the follower (the
    policy replaces the leader). Used for the physics plant and for any copy that must match it
    index for index (e.g. a rendering-only plant).
    """
    unknown = set(roles) - set(ARM_ROLES)
    if unknown or FOLLOWER not in roles:
        raise ValueError(f"a station's arms are {ARM_ROLES} or the follower alone, got {tuple(roles)}")
    add_models_package(parser.package_map())
    table = parser.AddModels(url=model_url("table.sdf"))[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("top", table))
    instances = {}
    bases = {LEADER: config.leader_base, FOLLOWER: config.follower_base}
    for role in (r for r in ARM_ROLES if r in roles):
        base = bases[role]
        parser.SetAutoRenaming(True)
        instance = parser.AddModels(url=ARM_MODEL)[0]
        plant.RenameModelInstance(instance, role)
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("link1", instance), RigidTransform(base))
        instances[role] = instance
    apply_viscous_friction(plant, list(instances.values()), config.motor)
    if scene is not None:
        scene(plant, parser)
    return instances


def AddStationPlant(
    builder: DiagramBuilder,
    config: StationConfig,
    scene: SceneHook | None = None,
    roles: Sequence[str] = ARM_ROLES,
):
    """Adds the plant with the table, the arms of ``roles`` and the scene; returns (plant, scene_graph, arms).

    ``arms`` maps each role ("leader", "follower") to its :class:`ArmJoints`. The plant is
    finalized and its default positions are ``config.initial_positions`` for every arm.
    """
    config.validate()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=config.time_step,
            discrete_contact_approximation=config.discrete_contact_approximation,
            contact_model="point",
        ),
        builder,
    )
    plant.set_name("plant")
    instances = PopulateStationModels(plant, Parser(plant), config, scene, roles)
    plant.Finalize()

    if LEADER in instances:
        # The leader moves in free air: exclude its geometry from all contact.
        leader_bodies = [plant.get_body(i) for i in plant.GetBodyIndices(instances[LEADER])]
        all_bodies = [plant.get_body(BodyIndex(i)) for i in range(plant.num_bodies())]
        scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration().ExcludeBetween(
                plant.CollectRegisteredGeometries(leader_bodies), plant.CollectRegisteredGeometries(all_bodies)
            )
        )

    arms = {role: ArmJoints.of(plant, instance) for role, instance in instances.items()}
    q0 = plant.GetDefaultPositions()
    for arm in arms.values():
        arm.set_motor_positions(plant, q0, config.initial_positions)
    plant.SetDefaultPositions(q0)
    return plant, scene_graph, arms


def MakeBilateralStation(
    config: StationConfig | None = None,
    *,
    operator_plan: WaypointPlan | None = None,
    operator: System | None = None,
    scene: SceneHook | None = None,
    meshcat: Meshcat | None = None,
    disturbance_input: bool = False,
    scene_forces: Callable[[MultibodyPlant], System] | None = None,
    cameras: CameraConfig | None = None,
    object_color: Sequence[float] | None = None,
) -> Diagram:
    """Builds the teleoperation diagram; returns it (named "bilateral_station").

    The operator is either a scripted ``operator_plan`` or an ``operator`` system (e.g. one that
    reacts to what the hand feels): its output port 0 is the hand target [θ*, ω*] (10), and an
    input port named ``hand_torque``, if it has one, receives the hand's torque on the leader.
    Neither means no operator input: the hand is off the leader. With
    ``disturbance_input``, the diagram has an input port ``disturbance_torque`` (10, motor side,
    [leader, follower], N·m) of torques applied to the joints besides the motors and the hand,
    e.g. to push on an arm in an experiment. ``scene_forces(plant)`` builds a system (named
    "scene_forces") with a ``plant_state`` input and a ``generalized_force`` output (nv) that acts
    on the scene's own joints, e.g. a drawer that jams once it has derailed.

    Exported outputs: ``leader_state``, ``follower_state`` (15 each, [θ, ω̂, τ̂_res]),
    ``leader_disturbance``, ``follower_disturbance`` (τ̂_dis), ``current`` (10, [leader,
    follower], A), ``hand_target`` (10, [θ*, ω*]), ``hand_torque`` (5, the operator's torque on
    the leader's motors), ``follower_contact_torque`` (5, the simulator's generalized contact
    forces on the follower, motor side), ``plant_state``, and the plant's two force inputs
    ``actuation`` and ``applied_generalized_force`` (for replaying a run on the bare plant).
    With ``cameras``, also ``gripper_image`` and ``overhead_image`` (``ImageRgba8U``, rendered only
    when evaluated, from a rendering-only scene: see :mod:`biact_drake.cameras`). ``object_color``
    (R, G, B in [0, 1]) paints the task objects that colour in those images only, as
    ``PerturbationConfig.object_color`` does in autonomous mode (e.g. demonstrations whose objects'
    colours are randomised).
    """
    config = config or StationConfig()
    config.validate()
    perturbation = PerturbationConfig(object_color=None if object_color is None else [float(c) for c in object_color])
    perturbation.validate()
    builder = DiagramBuilder()
    plant, scene_graph, arms = AddStationPlant(builder, config, scene)
    observer, controller, motors = _AddControlLoop(builder, plant, arms, config, config.controller)

    if operator is not None and operator_plan is not None:
        raise ValueError("give the station an operator_plan or an operator system, not both")
    engaged = operator is not None or operator_plan is not None
    if operator is None:
        operator = MakeScriptedOperator(operator_plan, config.initial_positions)
    operator.set_name("operator")
    builder.AddSystem(operator)
    hand = builder.AddNamedSystem("hand", OperatorHand(plant, arms[LEADER], config.operator, engaged=engaged))
    if operator.HasInputPort("hand_torque"):
        builder.Connect(hand.hand_torque_output, operator.GetInputPort("hand_torque"))
    builder.Connect(operator.get_output_port(0), hand.hand_target_input)
    builder.Connect(plant.get_state_output_port(), hand.plant_state_input)
    # Generalized forces besides the motors: the hand, and optionally disturbances and the scene's.
    applied_forces = [hand.applied_force_output]
    if disturbance_input:
        to_generalized = np.hstack([arms[role].motor_to_generalized_force() for role in ARM_ROLES])
        disturbance = builder.AddNamedSystem("disturbance_to_generalized", MatrixGain(to_generalized))
        builder.ExportInput(disturbance.get_input_port(), "disturbance_torque")
        applied_forces.append(disturbance.get_output_port())
    if scene_forces is not None:
        applied_forces.append(_AddSceneForces(builder, plant, scene_forces))
    _ConnectAppliedForces(builder, plant, applied_forces)

    for role in ARM_ROLES:
        builder.ExportOutput(observer.state_outputs[role], f"{role}_state")
        builder.ExportOutput(observer.disturbance_outputs[role], f"{role}_disturbance")
    builder.ExportOutput(controller.current_output, "current")
    builder.ExportOutput(operator.get_output_port(0), "hand_target")
    builder.ExportOutput(hand.hand_torque_output, "hand_torque")
    builder.ExportOutput(motors.actuation_output, "actuation")
    builder.ExportOutput(hand.applied_force_output, "applied_generalized_force")
    _ExportSceneOutputs(builder, config, scene, plant, scene_graph, arms[FOLLOWER], cameras, meshcat, perturbation)
    diagram = builder.Build()
    diagram.set_name("bilateral_station")
    return diagram


def MakeAutonomousStation(
    config: StationConfig | None = None,
    *,
    policy=None,
    execution: ExecutionConfig | None = None,
    scene: SceneHook | None = None,
    scene_forces: Callable[[MultibodyPlant], System] | None = None,
    cameras: CameraConfig | None = None,
    force_filter_cutoff_hz: float = RecorderConfig.force_filter_cutoff_hz,
    force_channel: bool | None = None,
    perturbation: PerturbationConfig | None = None,
    meshcat: Meshcat | None = None,
) -> Diagram:
    """Builds the autonomous diagram (named "autonomous_station"): a policy replaces the leader.

    The plant holds the follower and its scene only (in the lab the policy replaces the leader
    arm, so no leader is simulated). Plant, motors, observer, cameras and controller are those of
    :func:`MakeBilateralStation`; the controller runs in its ``autonomous`` mode, coupled to the
    leader command. The follower's state goes through the recorder's τ̂ low-pass
    (``force_filter_cutoff_hz``, as the training episodes were recorded) before the policy sees it.

    ``policy`` (anything with ``chunk_size``, ``action_dim`` and ``predict``, see
    :mod:`biact_drake.policy.system`) is added as the system "policy", executed as ``execution``
    says; it needs ``cameras``. Without a policy the diagram has an input port ``leader_command``
    (15) instead, e.g. for a scripted command. ``force_channel`` (default: on unless the policy is
    a w/o-force one, ``action_dim`` 10) keeps Kf as configured on the joints
    ``execution.force_channel`` names (all, or the gripper only); off sets Kf = 0, so the follower
    runs the position and velocity channels only and ignores the command's τ (the paper's "w/o
    force" ablation).

    Exported outputs: ``follower_state`` (15, [θ, ω̂, τ̂_res]), ``follower_state_filtered`` (what
    the policy reads), ``follower_disturbance``, ``leader_command`` (15, what the controller
    follows), ``current`` (5, A), ``follower_contact_torque``, ``plant_state``, ``actuation``;
    with a policy ``policy_counts`` (:data:`biact_drake.policy.system.COUNTERS`); with
    ``cameras`` the two images.

    ``perturbation`` (robustness sweeps) changes the rendering scene's lights and the cameras'
    poses, and adds Gaussian noise (a seeded C++ sequence, one sample per policy step) to the τ̂
    the policy reads; the object's offset and mass are the scene's and the trial's business
    (:mod:`biact_drake.evaluate`).
    """
    from biact_drake.policy.system import BiActPolicySystem, MakeCommandHold, command_limits

    config = config or StationConfig()
    config.validate()
    execution = execution or ExecutionConfig()
    execution.validate()
    if force_channel is None:  # the policy's variant decides, then the execution config
        force_channel = policy is None or int(policy.action_dim) == ARM_STATE_SIZE
    channels = execution.force_channel if force_channel else "none"
    gains = config.controller
    if channels != "all":
        kept = [0.0] * (NUM_JOINTS - 1) + [gains.force_gain[-1] if channels == "gripper" else 0.0]
        gains = dc.replace(gains, force_gain=kept)

    builder = DiagramBuilder()
    plant, scene_graph, arms = AddStationPlant(builder, config, scene, roles=(FOLLOWER,))
    observer, controller, motors = _AddControlLoop(builder, plant, arms, config, gains, autonomous=True)
    if scene_forces is not None:
        _ConnectAppliedForces(builder, plant, [_AddSceneForces(builder, plant, scene_forces)])
    (filtered,) = AddForceFilter(
        builder, [observer.state_outputs[FOLLOWER]], force_filter_cutoff_hz, config.control_period
    )

    initial_command = np.concatenate([config.initial_positions, np.zeros(2 * NUM_JOINTS)])
    if policy is None:
        builder.ExportInput(controller.leader_command_input, "leader_command")
    else:
        system = builder.AddSystem(
            BiActPolicySystem(
                policy,
                execution,
                initial_command=initial_command,
                limits=command_limits(plant, arms[FOLLOWER], config.nominal, execution),
                control_period=config.control_period,
            )
        )
        policy_state = filtered
        if perturbation is not None and perturbation.torque_noise > 0:
            policy_state = _AddTorqueNoise(builder, filtered, perturbation, 1.0 / execution.rate_hz)
        builder.Connect(policy_state, system.follower_state_input)
        if execution.hold == "foh":
            hold = builder.AddNamedSystem("command_hold", MakeCommandHold(initial_command, config.control_period))
            builder.Connect(system.command_step_output, hold.get_input_port())
            command = hold.get_output_port()
        else:
            command = system.command_output
        builder.Connect(command, controller.leader_command_input)
        builder.ExportOutput(command, "leader_command")
        builder.ExportOutput(system.counts_output, "policy_counts")

    builder.ExportOutput(observer.state_outputs[FOLLOWER], "follower_state")
    builder.ExportOutput(filtered, "follower_state_filtered")
    builder.ExportOutput(observer.disturbance_outputs[FOLLOWER], "follower_disturbance")
    builder.ExportOutput(controller.current_output, "current")
    builder.ExportOutput(motors.actuation_output, "actuation")
    images = _ExportSceneOutputs(
        builder, config, scene, plant, scene_graph, arms[FOLLOWER], cameras, meshcat, perturbation
    )
    if policy is not None:
        for camera, port in system.image_inputs.items():
            if camera not in images:
                raise ValueError(f"the policy uses a camera {camera!r} the station does not have ({sorted(images)})")
            builder.Connect(images[camera], port)
    diagram = builder.Build()
    diagram.set_name("autonomous_station")
    return diagram


def _AddControlLoop(
    builder: DiagramBuilder,
    plant: MultibodyPlant,
    arms: dict,
    config: StationConfig,
    gains: ControllerConfig,
    *,
    autonomous: bool = False,
):
    initial_command = np.concatenate([config.initial_positions, np.zeros(2 * NUM_JOINTS)])
    """Observer, controller and motors of the station's arms (in ARM_ROLES order), wired in a loop.

    Every arm of ``arms`` is observed and driven: both against each other in teleoperation, the
    follower alone against the controller's ``leader_command`` input when ``autonomous``.
    Returns (observer, controller, motors).
    """
    roles = [role for role in ARM_ROLES if role in arms]
    period = config.control_period
    arm_list = [arms[role] for role in roles]
    initial = np.tile(config.initial_positions, len(roles))
    observer = builder.AddNamedSystem(
        "observer",
        ArmObserver(
            plant,
            arm_list,
            roles,
            config.observer,
            config.nominal,
            counts_per_rev=config.motor.encoder_counts_per_rev,
            period=period,
            initial_positions=initial,
        ),
    )
    controller = builder.AddNamedSystem(
        "controller",
        BilateralController(
            gains,
            config.nominal,
            autonomous=autonomous,
            period=period,
            initial_input=np.concatenate([observer.initial_estimates, initial_command])
            if autonomous
            else observer.initial_estimates,
        ),
    )
    builder.Connect(plant.get_state_output_port(), observer.plant_state_input)
    builder.Connect(controller.current_output, observer.current_input)
    builder.Connect(observer.estimates_output, controller.estimates_input)

    # All arms' motors in one stacked model: the same per-arm math, half the per-step overhead.
    motors = builder.AddNamedSystem("motors", MotorModel(plant, arm_list, config.motor))
    builder.Connect(controller.current_output, motors.current_input)
    builder.Connect(plant.get_state_output_port(), motors.plant_state_input)
    builder.Connect(motors.actuation_output, plant.get_actuation_input_port())
    return observer, controller, motors


def _AddSceneForces(builder: DiagramBuilder, plant: MultibodyPlant, scene_forces) -> OutputPort:
    forces = scene_forces(plant)
    forces.set_name("scene_forces")
    builder.AddSystem(forces)
    builder.Connect(plant.get_state_output_port(), forces.GetInputPort("plant_state"))
    return forces.GetOutputPort("generalized_force")


def _ConnectAppliedForces(builder: DiagramBuilder, plant: MultibodyPlant, forces: list[OutputPort]) -> None:
    """Sums the generalized forces (besides the motors') into the plant's applied-force input."""
    if len(forces) == 1:
        builder.Connect(forces[0], plant.get_applied_generalized_force_input_port())
        return
    applied = builder.AddNamedSystem("applied_forces", Adder(len(forces), plant.num_velocities()))
    for k, port in enumerate(forces):
        builder.Connect(port, applied.get_input_port(k))
    builder.Connect(applied.get_output_port(), plant.get_applied_generalized_force_input_port())


def _AddTorqueNoise(builder: DiagramBuilder, state: OutputPort, perturbation, period: float) -> OutputPort:
    """``state`` (15) with zero-mean Gaussian noise of ``perturbation.torque_noise`` N·m on its τ
    part, a fresh sample every ``period`` (drawn up front from ``noise_seed``, played in C++)."""
    horizon = 600.0  # s: longer than any trial; held constant after
    times = np.arange(0.0, horizon, period)
    rng = np.random.default_rng(perturbation.noise_seed)
    samples = np.zeros((ARM_STATE_SIZE, len(times)))
    samples[2 * NUM_JOINTS :] = rng.normal(0.0, perturbation.torque_noise, (NUM_JOINTS, len(times)))
    noise = builder.AddNamedSystem("torque_noise", TrajectorySource(PiecewisePolynomial.ZeroOrderHold(times, samples)))
    noisy = builder.AddNamedSystem("noisy_follower_state", Adder(2, ARM_STATE_SIZE))
    builder.Connect(state, noisy.get_input_port(0))
    builder.Connect(noise.get_output_port(), noisy.get_input_port(1))
    return noisy.get_output_port()


def _ExportSceneOutputs(
    builder, config, scene, plant, scene_graph, follower: ArmJoints, cameras, meshcat, perturbation=None
) -> dict:
    """Exports ``follower_contact_torque`` and ``plant_state``, the cameras' images (returned by
    camera name) and adds the Meshcat visualizer; shared by both stations."""
    # The simulator's contact torque on the follower, motor side (ground truth for tests and logs).
    contact_to_motor = builder.AddNamedSystem(
        "follower_contact_to_motor", MatrixGain(_instance_motor_projection(plant, follower))
    )
    builder.Connect(
        plant.get_generalized_contact_forces_output_port(follower.instance), contact_to_motor.get_input_port()
    )
    builder.ExportOutput(contact_to_motor.get_output_port(), "follower_contact_torque")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    images = {}
    if cameras is not None:
        from biact_drake.cameras import AddCameras  # cameras.py builds on this module

        images = AddCameras(builder, config, scene, plant, cameras, perturbation)
        for name, port in images.items():
            builder.ExportOutput(port, f"{name}_image")
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration, prefix="station")
        )
        visualizer.set_name(VISUALIZER)
        frame_meshcat(meshcat, config)
    return images


def frame_meshcat(meshcat: Meshcat, config: StationConfig) -> None:
    """Points Meshcat's camera at the lab (``config.view_position`` → ``view_target``); a page saved
    with ``StaticHtml`` keeps the pose."""
    meshcat.SetCameraPose(np.asarray(config.view_position, float), np.asarray(config.view_target, float))


def _instance_motor_projection(plant: MultibodyPlant, arm: ArmJoints) -> np.ndarray:
    """Pᵀ restricted to one instance's velocities: (5, nv_instance), for per-instance ports."""
    instance_v = _instance_velocity_indices(plant, arm.instance)
    return arm.motor_to_velocity[instance_v].T


def _instance_velocity_indices(plant: MultibodyPlant, instance) -> np.ndarray:
    """Plant-wide velocity indices of an instance, in the order of its per-instance vectors."""
    marker = np.arange(plant.num_velocities(), dtype=float)
    return plant.GetVelocitiesFromArray(instance, marker).astype(int)
