"""The arms' hardware: current-controlled motors with friction, and quantising encoders.

Per motor (XM430-W350-like servo in current mode), at the output shaft:

    τ = K_t · clip(I, ±I_max) − F_c · clip(ω/ε, ±1) − b ω

Coulomb friction is a steep ramp of width ε (``friction_velocity_scale``) rather than a sign
function, so that the 1 ms explicit step stays stable at rest. The torque reaches the plant
through the arm's transmission (the gripper motor pushes its finger with τ / r_g).

The motor is memoryless and sits on the plant's 1 kHz step, so it is built from Drake's C++
primitives (Multiplexer, Saturation, MatrixGain): a Python system here costs 15-30 µs per step,
a tenth of the plant or more. The encoders are rounding to whole counts (:func:`quantize`); the
observers sample them in C++ (``WrapToSystem``, see :class:`biact_drake.observers.ArmObserver`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import MatrixGain, Multiplexer, Saturation

from biact_drake.arm import TRANSMISSION, ArmJoints
from biact_drake.config import MODEL_JOINTS, NUM_JOINTS, MotorConfig


def quantize(angle: np.ndarray, counts_per_rev: int) -> np.ndarray:
    """An absolute encoder's reading: the angle rounded to whole counts."""
    step = 2.0 * np.pi / counts_per_rev
    return np.rint(angle / step) * step


class MotorModel(Diagram):
    """The motors of one or more arms (five each, stacked in the order given).

    Per motor: current command → K_t · clip(I, ±I_max) − F_c · clip(ω/ε, ±1), through the
    arm's transmission onto the plant's actuators. The viscous term b ω is not computed here:
    :func:`apply_viscous_friction` makes it the joints' damping in the plant, which Drake
    integrates implicitly (exact at any b, and free at run time).

    .. pydrake_system::

        name: MotorModel
        input_ports:
        - current
        - plant_state
        output_ports:
        - actuation

    ``current`` (A, 5 per arm) is the latched driver command; ``plant_state`` is the plant's
    full state (for the true motor velocity); ``actuation`` is the plant's whole actuation vector.
    """

    def __init__(self, plant: MultibodyPlant, arms: Sequence[ArmJoints], config: MotorConfig):
        super().__init__()
        config.validate()
        builder = DiagramBuilder()
        n = NUM_JOINTS * len(arms)
        ratio = np.tile(TRANSMISSION, len(arms))
        actuator = np.concatenate([arm.actuator_indices for arm in arms])
        # The plant's state [q, v] → motor velocities ω / ε.
        velocity_index = plant.num_positions() + np.concatenate([arm.velocity_indices for arm in arms])
        scaled_velocity = np.zeros((n, plant.num_multibody_states()))
        scaled_velocity[np.arange(n), velocity_index] = 1.0 / (ratio * config.friction_velocity_scale)
        # Motor torques → the plant's actuation vector (actuator effort = torque / ratio).
        to_actuation = np.zeros((plant.num_actuators(), n))
        to_actuation[actuator, np.arange(n)] = 1.0 / ratio
        coulomb = np.tile(config.coulomb_friction, len(arms))

        # One Saturation does both nonlinearities: the current clamp and the Coulomb ramp's shape.
        inputs = builder.AddNamedSystem("inputs", Multiplexer([n, n]))
        velocity = builder.AddNamedSystem("scaled_velocity", MatrixGain(scaled_velocity))
        limits = builder.AddNamedSystem(
            "limits",
            Saturation(
                np.concatenate([-config.current_limit * np.ones(n), -np.ones(n)]),
                np.concatenate([config.current_limit * np.ones(n), np.ones(n)]),
            ),
        )
        torque = builder.AddNamedSystem(
            "torque", MatrixGain(np.hstack([to_actuation * config.torque_constant, -to_actuation @ np.diag(coulomb)]))
        )
        builder.Connect(velocity.get_output_port(), inputs.get_input_port(1))
        builder.Connect(inputs.get_output_port(), limits.get_input_port())
        builder.Connect(limits.get_output_port(), torque.get_input_port())
        builder.ExportInput(inputs.get_input_port(0), "current")
        builder.ExportInput(velocity.get_input_port(), "plant_state")
        builder.ExportOutput(torque.get_output_port(), "actuation")
        builder.BuildInto(self)
        self.current_input = self.GetInputPort("current")
        self.plant_state_input = self.GetInputPort("plant_state")
        self.actuation_output = self.GetOutputPort("actuation")


def apply_viscous_friction(plant: MultibodyPlant, instances: Sequence[ModelInstanceIndex], config: MotorConfig) -> None:
    """Sets each motor's viscous friction b as its joint's damping (b / ratio² in joint units).

    Must run before the plant is finalized (Drake fixes joint damping defaults at Finalize).
    """
    for instance in instances:
        for name, b, ratio in zip(MODEL_JOINTS, config.viscous_friction, TRANSMISSION, strict=True):
            plant.GetJointByName(name, instance).set_default_damping_vector([b / ratio**2])
