"""Velocity estimation, disturbance observer (DOB) and reaction-force observer (RFOB).

Per joint, in the acceleration-reference form of DESIGN.md ("Control"):

    ω̂     = g_v s/(s+g_v) θ
    τ̂_dis = g_d/(s+g_d) (τ_ref + J_n g_d ω̂) − J_n g_d ω̂                       (= LPF(τ_ref − J_n ω̇))
    τ̂_res = g_r/(s+g_r) (τ_ref + J_n g_r ω̂ − τ_grav(θ) − τ_fric(ω̂)) − J_n g_r ω̂

τ̂_res is the reaction torque: the torque the arm exerts on its surroundings, i.e. the negative
of the generalized force that the operator's hand or a contact applies to the joint.

The filters are discretised with backward Euler at the control period h. The filter steps are
plain functions, the one definition of the math; :class:`ArmObserver` samples the encoders and
runs all three for several arms at once in one 1 kHz update. Because the steps are linear in
their arguments, the observer compiles them once into a single matrix (probing them with unit
vectors), so an update is a handful of numpy calls: one Python system per observer per arm, or
a dozen small numpy operations per step, would cost more than the plant itself.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import BasicVector, LeafSystem

from biact_drake.arm import TRANSMISSION, ArmJoints
from biact_drake.config import ARM_STATE_SIZE, NUM_JOINTS, NominalModelConfig, ObserverConfig
from biact_drake.motor import quantize
from biact_drake.resources import add_models_package, model_url

ARM_MODEL = model_url("omx_arm.sdf")


def pseudo_derivative_step(theta, theta_prev, omega_prev, cutoff: float, h: float):
    """One step of ω̂ = g s/(s+g) θ."""
    return (omega_prev + cutoff * (theta - theta_prev)) / (1.0 + cutoff * h)


def observer_step(filter_prev, torque, omega, inertia, cutoff: float, h: float):
    """One step of g/(s+g)(u + J g ω) − J g ω for input torque u; returns (filter state, estimate)."""
    momentum = inertia * cutoff * omega
    filtered = (filter_prev + cutoff * h * (torque + momentum)) / (1.0 + cutoff * h)
    return filtered, filtered - momentum


def linear_map(function, input_size: int) -> np.ndarray:
    """The matrix of a linear function of one vector, found by probing it with unit vectors."""
    columns = [np.asarray(function(e), dtype=float) for e in np.eye(input_size)]
    matrix = np.stack(columns, axis=1)
    # Linearity check on a random input: a non-linear function must not be compiled silently.
    probe = np.random.default_rng(0).standard_normal(input_size)
    if not np.allclose(matrix @ probe, function(probe), rtol=1e-9, atol=1e-9):
        raise ValueError(f"{function} is not linear in its input")
    return matrix


class NominalArmModel:
    """The observers' idea of the arms' gravity: the arm model with scaled masses, no geometry.

    For this arm, gravity loads only the three pitch joints, and every link's lever arm about a
    pitch axis is a sum of a·cos φ + c·sin φ over the cumulative pitch angles φ. So
    τ_grav(θ) = G [cos φ; sin φ] exactly; G is fitted once from the nominal MultibodyPlant
    (the fit is checked to be exact, so a model that breaks this structure is an error, not a
    silent approximation). The plant is kept on ``self.plant``.
    """

    _PITCH_JOINTS = (1, 2, 3)  # shoulder, elbow, wrist

    def __init__(self, num_arms: int, mass_scale: float = 1.0):
        plant = MultibodyPlant(0.0)
        parser = Parser(plant)
        add_models_package(parser.package_map())
        parser.SetAutoRenaming(True)
        instances = []
        for _ in range(num_arms):
            instance = parser.AddModels(url=ARM_MODEL)[0]
            plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("link1", instance), RigidTransform())
            instances.append(instance)
        plant.Finalize()
        self.plant = plant
        self.num_arms = num_arms
        self.arms = [ArmJoints.of(plant, instance) for instance in instances]
        context = plant.CreateDefaultContext()
        for i in range(plant.num_bodies()):
            body = plant.get_body(BodyIndex(i))
            if body.default_mass() > 0:
                body.SetMass(context, body.default_mass() * mass_scale)
        self._context = context
        # With only 1-dof joints on a welded base, q and v share their indices.
        assert all(np.array_equal(arm.position_indices, arm.velocity_indices) for arm in self.arms)
        self._motor_to_joint = np.hstack([arm.motor_to_velocity for arm in self.arms])  # (nq, 5N)

        # φ = cumulative pitch angles; features sin([φ + π/2, φ]) = [cos φ, sin φ].
        n = NUM_JOINTS * num_arms
        cumulative = np.zeros((3 * num_arms, n))
        for k in range(num_arms):
            for row, joint in enumerate(self._PITCH_JOINTS):
                cumulative[3 * k + row, NUM_JOINTS * k + 1 : NUM_JOINTS * k + joint + 1] = 1.0
        self._phase = np.vstack([cumulative, cumulative])
        self._offset = np.concatenate([np.full(3 * num_arms, np.pi / 2), np.zeros(3 * num_arms)])
        samples = np.random.default_rng(1).uniform(-2.0, 2.0, size=(40, n))
        features = np.sin(samples @ self._phase.T + self._offset)
        torques = np.array([self.gravity_torque_exact(theta) for theta in samples])
        solution, *_ = np.linalg.lstsq(features, torques, rcond=None)
        self._gravity_matrix = solution.T
        worst = np.abs(features @ solution - torques).max()
        if worst > 1e-9:
            raise ValueError(f"the arm model's gravity is not of the form G[cos φ; sin φ] (residual {worst:.2e} N·m)")

    def gravity_torque_exact(self, motor_angles: np.ndarray) -> np.ndarray:
        """τ_grav(θ) from the MultibodyPlant itself (slow: for fitting and tests)."""
        self.plant.SetPositions(self._context, self._motor_to_joint @ motor_angles)
        return -self._motor_to_joint.T @ self.plant.CalcGravityGeneralizedForces(self._context)

    @property
    def num_features(self) -> int:
        return self._phase.shape[0]

    def features(self, motor_angles: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """[cos φ; sin φ] of the cumulative pitch angles φ of ``scale`` · motor_angles."""
        return np.sin(self._phase @ (motor_angles * scale) + self._offset)

    def torque_from_features(self, features: np.ndarray) -> np.ndarray:
        return self._gravity_matrix @ features

    def gravity_torque(self, motor_angles: np.ndarray) -> np.ndarray:
        """τ_grav(θ): motor torques (5 per arm) that hold the arms still against gravity."""
        return self.torque_from_features(self.features(motor_angles))


class ArmObserver(LeafSystem):
    """Encoder sampling, velocity, DOB and RFOB for the named arms, in one 1 kHz update.

    At each update the encoders are sampled (the plant's motor angles quantised to
    ``encoder_counts_per_rev``) and the three filters step once. ``current`` is the controller's
    latched command; K_tn·current is the τ_ref that the DOB and RFOB see, paired with the angle
    sample it produced (the command latched one period before). The RFOB's friction
    compensation uses the previous velocity estimate (1 ms old), which keeps the step linear.

    .. pydrake_system::

        name: ArmObserver
        input_ports:
        - plant_state
        - current
        output_ports:
        - estimates
        - <arm>_state
        - <arm>_disturbance

    ``estimates`` stacks, per arm in ``arm_names`` order, [θ, ω̂, τ̂_res, τ̂_dis] (20 numbers):
    what the controller reads, in one port evaluation. ``<arm>_state`` is that arm's 15-vector
    [θ, ω̂, τ̂_res] and ``<arm>_disturbance`` its τ̂_dis (5).
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        arms: Sequence[ArmJoints],
        arm_names: Sequence[str],
        observer: ObserverConfig,
        nominal: NominalModelConfig,
        *,
        counts_per_rev: int,
        period: float,
        initial_positions: np.ndarray,
    ):
        super().__init__()
        observer.validate()
        nominal.validate()
        if len(arms) != len(arm_names):
            raise ValueError("ArmObserver needs one name per arm")
        self.arm_names = tuple(arm_names)
        num_arms = len(self.arm_names)
        n = NUM_JOINTS * num_arms
        self._n = n
        self._config = observer
        self._kt = nominal.torque_constant
        self.nominal_model = NominalArmModel(num_arms, nominal.mass_scale)
        self._q_index = np.concatenate([arm.position_indices for arm in arms])
        inertia = np.tile(nominal.inertia, num_arms)
        coulomb = np.tile(nominal.coulomb_friction, num_arms)
        viscous = np.tile(nominal.viscous_friction, num_arms)
        gravity = self.nominal_model
        num_features = gravity.num_features
        # Encoder: counts = rint(q / (ratio · step)); the step function turns counts into angles.
        encoder_step = 2.0 * np.pi / counts_per_rev
        self._counts_per_unit = 1.0 / (np.tile(TRANSMISSION, num_arms) * encoder_step)
        self._inverse_velocity_scale = 1.0 / nominal.friction_velocity_scale
        self._encoder_step = encoder_step

        # One update, as one matrix applied to
        #   z = [previous estimates (4n), y_dis, y_res, τ_ref (3n), encoder counts (n),
        #        gravity features (num_features), friction ramp clip(ω_prev/ε, ±1) (n), current (n)]
        # giving [estimates (4n), y_dis, y_res, τ_ref for the next update (3n)]. The nonlinear
        # pieces (rounding, the sines of the gravity model, the friction ramp) are computed
        # outside; every linear operation, including the scalings, lives in the matrix.
        sizes = [4 * n, n, n, n, n, num_features, n, n]

        def step(z):
            previous, y_dis, y_res, torque, counts, features, ramp, current = np.split(z, np.cumsum(sizes)[:-1])
            previous = previous.reshape(num_arms, 4, NUM_JOINTS)
            theta_prev, omega_prev = previous[:, 0].ravel(), previous[:, 1].ravel()
            theta = counts * encoder_step
            omega = pseudo_derivative_step(theta, theta_prev, omega_prev, observer.velocity_cutoff, period)
            y_dis, disturbance = observer_step(y_dis, torque, omega, inertia, observer.dob_cutoff, period)
            if not observer.disturbance_observer:
                disturbance = np.zeros(n)
            load = np.zeros(n)
            if observer.gravity_compensation:
                load = load + gravity.torque_from_features(features)
            if observer.friction_compensation:
                # friction_torque(ω_prev) with its ramp precomputed: F_c·ramp + b·ω_prev.
                load = load + coulomb * ramp + viscous * omega_prev
            y_res, reaction = observer_step(y_res, torque - load, omega, inertia, observer.rfob_cutoff, period)
            next_torque = nominal.torque_constant * current
            return np.concatenate([self._stack(theta, omega, reaction, disturbance), y_dis, y_res, next_torque])

        self._step_matrix = linear_map(step, sum(sizes))
        self._omega_index = np.arange(4 * n).reshape(num_arms, 4, NUM_JOINTS)[:, 1].ravel()

        theta0 = quantize(np.asarray(initial_positions, dtype=float).reshape(n), counts_per_rev)
        gravity0 = self.nominal_model.gravity_torque(theta0)
        zeros = np.zeros(n)
        # The DOB's filter starts at the gravity load, so that the arms start held.
        disturbance0 = gravity0 if observer.disturbance_observer else zeros

        self.plant_state_input = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self.current_input = self.DeclareVectorInputPort("current", n)
        self._estimates = self.DeclareDiscreteState(self._stack(theta0, zeros, zeros, disturbance0))
        # Filter memory: [y_dis, y_res, τ_ref of the last period, update count]. Starting with
        # y_dis = τ_ref = τ_grav(θ0) means the arms start held, without a sag transient.
        self._memory = self.DeclareDiscreteState(np.concatenate([gravity0, zeros, gravity0, [0.0]]))
        self.estimates_output = self.DeclareStateOutputPort("estimates", self._estimates)
        self.state_outputs = {}
        self.disturbance_outputs = {}
        for k, name in enumerate(self.arm_names):
            base = 4 * NUM_JOINTS * k
            self.state_outputs[name] = self.DeclareVectorOutputPort(
                f"{name}_state", ARM_STATE_SIZE, self._slice_output(base, ARM_STATE_SIZE), {self.xd_ticket()}
            )
            self.disturbance_outputs[name] = self.DeclareVectorOutputPort(
                f"{name}_disturbance",
                NUM_JOINTS,
                self._slice_output(base + ARM_STATE_SIZE, NUM_JOINTS),
                {self.xd_ticket()},
            )
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    @staticmethod
    def _stack(theta, omega, reaction, disturbance) -> np.ndarray:
        """Per-arm [θ, ω̂, τ̂_res, τ̂_dis] rows, flattened arm after arm."""
        return np.stack([a.reshape(-1, NUM_JOINTS) for a in (theta, omega, reaction, disturbance)], axis=1).ravel()

    def _slice_output(self, start: int, size: int):
        def calc(context, output: BasicVector):
            output.SetFromVector(context.get_discrete_state(self._estimates).value()[start : start + size])

        return calc

    def update_count(self, context) -> int:
        return int(context.get_discrete_state(self._memory).value()[-1])

    def _update(self, context, discrete_state):
        estimates = discrete_state.get_mutable_value(self._estimates)  # holds the previous values
        memory = discrete_state.get_mutable_value(self._memory)
        x = self.plant_state_input.Eval(context)
        counts = np.rint(x[self._q_index] * self._counts_per_unit)  # the encoders
        features = self.nominal_model.features(counts, self._encoder_step)
        ramp = np.minimum(np.maximum(estimates[self._omega_index] * self._inverse_velocity_scale, -1.0), 1.0)
        z = np.concatenate((estimates, memory[:-1], counts, features, ramp, self.current_input.Eval(context)))
        result = self._step_matrix @ z
        estimates[:] = result[: estimates.size]
        memory[:-1] = result[estimates.size :]
        memory[-1] += 1
