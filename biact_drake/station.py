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

from collections.abc import Callable

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import Diagram, DiagramBuilder, System
from pydrake.systems.primitives import Adder, MatrixGain

from biact_drake.arm import ArmJoints
from biact_drake.bilateral import BilateralController
from biact_drake.config import CameraConfig, StationConfig
from biact_drake.motor import MotorModel, apply_viscous_friction
from biact_drake.observers import ARM_MODEL, ArmObserver
from biact_drake.operator import MakeScriptedOperator, OperatorHand, WaypointPlan
from biact_drake.resources import add_models_package, model_url

LEADER, FOLLOWER = "leader", "follower"
VISUALIZER = "meshcat_visualizer"
ARM_ROLES = (LEADER, FOLLOWER)

# Adds task objects to the follower's side of the table: scene(plant, parser).
SceneHook = Callable[[MultibodyPlant, Parser], None]


def PopulateStationModels(plant: MultibodyPlant, parser: Parser, config: StationConfig, scene: SceneHook | None = None):
    """Adds the table, both arms (welded at their bases) and the scene to an unfinalized plant.

    Returns {"leader": instance, "follower": instance}. Used for the physics plant and for any
    copy that must match it index for index (e.g. a rendering-only plant).
    """
    add_models_package(parser.package_map())
    table = parser.AddModels(url=model_url("table.sdf"))[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("top", table))
    instances = {}
    for role, base in ((LEADER, config.leader_base), (FOLLOWER, config.follower_base)):
        parser.SetAutoRenaming(True)
        instance = parser.AddModels(url=ARM_MODEL)[0]
        plant.RenameModelInstance(instance, role)
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("link1", instance), RigidTransform(base))
        instances[role] = instance
    apply_viscous_friction(plant, list(instances.values()), config.motor)
    if scene is not None:
        scene(plant, parser)
    return instances


def AddStationPlant(builder: DiagramBuilder, config: StationConfig, scene: SceneHook | None = None):
    """Adds the plant with the table, both arms and the scene; returns (plant, scene_graph, arms).

    ``arms`` maps "leader" and "follower" to their :class:`ArmJoints`. The plant is finalized and
    its default positions are ``config.initial_positions`` for both arms.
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
    instances = PopulateStationModels(plant, Parser(plant), config, scene)
    plant.Finalize()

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
    when evaluated, from a rendering-only scene: see :mod:`biact_drake.cameras`).
    """
    config = config or StationConfig()
    config.validate()
    builder = DiagramBuilder()
    plant, scene_graph, arms = AddStationPlant(builder, config, scene)
    period = config.control_period
    arm_list = [arms[role] for role in ARM_ROLES]
    initial = np.tile(config.initial_positions, len(ARM_ROLES))

    observer = builder.AddNamedSystem(
        "observer",
        ArmObserver(
            plant,
            arm_list,
            ARM_ROLES,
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
            config.controller,
            config.nominal,
            period=period,
            initial_torque_reference=observer.nominal_model.gravity_torque(initial),
        ),
    )
    builder.Connect(plant.get_state_output_port(), observer.plant_state_input)
    builder.Connect(controller.current_output, observer.current_input)
    builder.Connect(observer.estimates_output, controller.estimates_input)

    # Both arms' motors in one stacked model: the same per-arm math, half the per-step overhead.
    motors = builder.AddNamedSystem("motors", MotorModel(plant, arm_list, config.motor))
    builder.Connect(controller.current_output, motors.current_input)
    builder.Connect(plant.get_state_output_port(), motors.plant_state_input)
    builder.Connect(motors.actuation_output, plant.get_actuation_input_port())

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
        forces = scene_forces(plant)
        forces.set_name("scene_forces")
        builder.AddSystem(forces)
        builder.Connect(plant.get_state_output_port(), forces.GetInputPort("plant_state"))
        applied_forces.append(forces.GetOutputPort("generalized_force"))
    if len(applied_forces) == 1:
        builder.Connect(hand.applied_force_output, plant.get_applied_generalized_force_input_port())
    else:
        applied = builder.AddNamedSystem("applied_forces", Adder(len(applied_forces), plant.num_velocities()))
        for k, port in enumerate(applied_forces):
            builder.Connect(port, applied.get_input_port(k))
        builder.Connect(applied.get_output_port(), plant.get_applied_generalized_force_input_port())

    # The simulator's contact torque on the follower, motor side (ground truth for tests and logs).
    follower = arms[FOLLOWER]
    contact_to_motor = builder.AddNamedSystem(
        "follower_contact_to_motor", MatrixGain(_instance_motor_projection(plant, follower))
    )
    builder.Connect(
        plant.get_generalized_contact_forces_output_port(follower.instance), contact_to_motor.get_input_port()
    )

    for role in ARM_ROLES:
        builder.ExportOutput(observer.state_outputs[role], f"{role}_state")
        builder.ExportOutput(observer.disturbance_outputs[role], f"{role}_disturbance")
    builder.ExportOutput(controller.current_output, "current")
    builder.ExportOutput(operator.get_output_port(0), "hand_target")
    builder.ExportOutput(hand.hand_torque_output, "hand_torque")
    builder.ExportOutput(contact_to_motor.get_output_port(), "follower_contact_torque")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    builder.ExportOutput(motors.actuation_output, "actuation")
    builder.ExportOutput(hand.applied_force_output, "applied_generalized_force")

    if cameras is not None:
        from biact_drake.cameras import AddCameras  # cameras.py builds on this module

        for name, port in AddCameras(builder, config, scene, plant, cameras).items():
            builder.ExportOutput(port, f"{name}_image")

    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration, prefix="station")
        )
        visualizer.set_name(VISUALIZER)
    diagram = builder.Build()
    diagram.set_name("bilateral_station")
    return diagram


def _instance_motor_projection(plant: MultibodyPlant, arm: ArmJoints) -> np.ndarray:
    """Pᵀ restricted to one instance's velocities: (5, nv_instance), for per-instance ports."""
    instance_v = _instance_velocity_indices(plant, arm.instance)
    return arm.motor_to_velocity[instance_v].T


def _instance_velocity_indices(plant: MultibodyPlant, instance) -> np.ndarray:
    """Plant-wide velocity indices of an instance, in the order of its per-instance vectors."""
    marker = np.arange(plant.num_velocities(), dtype=float)
    return plant.GetVelocitiesFromArray(instance, marker).astype(int)
