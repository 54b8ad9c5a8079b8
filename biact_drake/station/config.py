"""Configuration of the simulated lab: the station (arms, motors, observers, controller, the
operator's hand), its cameras, and the perturbations of a robustness trial.

Every field has a documented default; a YAML file states only what differs (see
:mod:`biact_drake.core.config` for how configs load and check themselves).
"""

import dataclasses as dc
import math
from pathlib import Path

from biact_drake.core.config import (
    NUM_JOINTS,
    ConfigError,
    Validated,
    check_number,
    check_per_joint,
    check_positive_int,
    check_scalar,
    filled,
    load_config,
    vector,
)


@dc.dataclass
class MotorConfig(Validated):
    """The simulated plant's true motors (XM430-W350-like); the observers never see these."""

    # K_t, N·m/A at the output shaft.
    torque_constant: float = 1.75
    # The driver clamps the current to ±current_limit, A.
    current_limit: float = 3.2
    # Coulomb friction per joint, N·m (XM430: 0.02-0.11).
    coulomb_friction: list[float] = vector(0.07, 0.09, 0.06, 0.05, 0.04)
    # Viscous friction per joint, N·m·s/rad.
    viscous_friction: list[float] = filled(NUM_JOINTS, 0.02)
    # Coulomb friction is the ramp F_c·clip(ω / scale, ±1), so the 1 ms explicit step stays stable.
    friction_velocity_scale: float = 0.02
    # Encoder resolution, counts per output revolution.
    encoder_counts_per_rev: int = 4096

    def validate(self):
        check_scalar("motor.torque_constant", self.torque_constant, positive=True)
        check_scalar("motor.current_limit", self.current_limit, positive=True)
        check_per_joint("motor.coulomb_friction", self.coulomb_friction, nonnegative=True)
        check_per_joint("motor.viscous_friction", self.viscous_friction, nonnegative=True)
        check_scalar("motor.friction_velocity_scale", self.friction_velocity_scale, positive=True)
        check_scalar("motor.encoder_counts_per_rev", self.encoder_counts_per_rev, positive=True)


@dc.dataclass
class NominalModelConfig(Validated):
    """What the observers and the controller believe about each arm."""

    # Nominal joint inertia J_n, kg·m² (motor side). The true inertia is configuration dependent
    # and includes the rotor's reflected inertia; these constants are deliberately off by 10-20 %.
    inertia: list[float] = vector(0.0115, 0.0120, 0.0100, 0.0090, 0.0095)
    # Nominal torque constant K_tn, N·m/A. Identified exactly here: an error of x % biases the
    # force channel by x % of the gravity load, and a released leader then drifts (try 1.70).
    torque_constant: float = 1.75
    # The controller clamps its current command here, A (the driver's own limit is higher).
    current_limit: float = 3.0
    # Nominal friction used by the RFOB's friction compensation.
    coulomb_friction: list[float] = filled(NUM_JOINTS, 0.05)
    viscous_friction: list[float] = filled(NUM_JOINTS, 0.015)
    friction_velocity_scale: float = 0.02
    # Scale on the link masses of the nominal gravity model (1.0 = the arm's SDF).
    mass_scale: float = 1.0

    def validate(self):
        check_per_joint("nominal.inertia", self.inertia, positive=True)
        check_scalar("nominal.torque_constant", self.torque_constant, positive=True)
        check_scalar("nominal.current_limit", self.current_limit, positive=True)
        check_per_joint("nominal.coulomb_friction", self.coulomb_friction, nonnegative=True)
        check_per_joint("nominal.viscous_friction", self.viscous_friction, nonnegative=True)
        check_scalar("nominal.friction_velocity_scale", self.friction_velocity_scale, positive=True)
        check_scalar("nominal.mass_scale", self.mass_scale, positive=True)


@dc.dataclass
class ObserverConfig(Validated):
    """The observers: cutoffs (rad/s) of the pseudo-differentiator, DOB and RFOB, and which
    compensations they apply (each can be switched off for ablations)."""

    velocity_cutoff: float = 200.0  # g_v
    dob_cutoff: float = 100.0  # g_d
    rfob_cutoff: float = 100.0  # g_r
    # The DOB runs and its estimate is added to τ_ref (acceleration control). Off: τ̂_dis ≡ 0,
    # the arms run on the PD and force terms alone (an ablation, and to show what breaks).
    disturbance_observer: bool = True
    # The RFOB subtracts τ_grav(θ) of the nominal model; off only to show what breaks.
    gravity_compensation: bool = True
    # How often τ_grav(θ) is recomputed, s (0: every control step). Gravity changes slowly: in
    # 10 ms it moves < 5 mN·m at the arm's fastest motions here, far below the estimates' jitter
    # (0.04-0.3 N·m), and recomputing it every 1 ms costs ≈ 10 µs per step (see the README).
    gravity_update_period: float = 0.01
    # The RFOB subtracts the nominal friction τ_fric(ω̂).
    friction_compensation: bool = True

    def validate(self):
        check_scalar("observer.velocity_cutoff", self.velocity_cutoff, positive=True)
        check_scalar("observer.dob_cutoff", self.dob_cutoff, positive=True)
        check_scalar("observer.rfob_cutoff", self.rfob_cutoff, positive=True)
        check_scalar("observer.gravity_update_period", self.gravity_update_period, nonnegative=True)


@dc.dataclass
class ControllerConfig(Validated):
    """Gains of the four-channel bilateral law (docs/design.md "Control")."""

    # Kp, 1/s² (acceleration per radian of error).
    position_gain: list[float] = filled(NUM_JOINTS, 400.0)
    # Kd, 1/s.
    velocity_gain: list[float] = filled(NUM_JOINTS, 40.0)
    # Kf, dimensionless torque gain on τ̂_l + τ̂_f. 0 turns the force channel off.
    force_gain: list[float] = filled(NUM_JOINTS, 1.0)
    # Communication delay, s (a whole number of control periods): each arm's law sees its
    # partner's state this late (teleop: the other arm; autonomous: the policy's command), as when
    # a real leader and follower sit apart. 0: the partner of the same control step.
    communication_delay: float = 0.0

    def validate(self):
        check_per_joint("controller.position_gain", self.position_gain, nonnegative=True)
        check_per_joint("controller.velocity_gain", self.velocity_gain, nonnegative=True)
        check_per_joint("controller.force_gain", self.force_gain, nonnegative=True)
        check_scalar("controller.communication_delay", self.communication_delay, nonnegative=True)


@dc.dataclass
class OperatorConfig(Validated):
    """The simulated human: a joint-space spring-damper on the leader toward a scripted target."""

    # K_h, N·m/rad, and D_h, N·m·s/rad, of the hand.
    stiffness: list[float] = vector(3.0, 3.0, 3.0, 2.0, 3.0)
    damping: list[float] = vector(0.2, 0.2, 0.2, 0.15, 0.15)

    def validate(self):
        check_per_joint("operator.stiffness", self.stiffness, nonnegative=True)
        check_per_joint("operator.damping", self.damping, nonnegative=True)


@dc.dataclass
class StationConfig(Validated):
    """A bilateral teleoperation station: two arms, their motors, observers and controller."""

    # Plant step, s (1 kHz, DESIGN.md).
    time_step: float = 0.001
    # Period of the encoder/observer/controller updates, s.
    control_period: float = 0.001
    # Drake's discrete contact solver; the gripper's coupler constraint needs the SAP family.
    discrete_contact_approximation: str = "lagged"
    # World positions (m) of the leader's and follower's base frames on the table.
    leader_base: list[float] = vector(0.0, 0.40, 0.0)
    follower_base: list[float] = vector(0.0, 0.0, 0.0)
    # Both arms start here (rad, motor side).
    initial_positions: list[float] = vector(0.0, -0.3, 0.3, 0.6, 1.0)
    # Where Meshcat's camera starts (world, m) and what it looks at: in front of the table and to
    # the follower's side, so both arms, the stand, the circle and the drawer fill the view (the
    # browser's default is framed for a robot ten times this size).
    view_position: list[float] = vector(0.50, -0.30, 0.34)
    view_target: list[float] = vector(0.12, 0.14, 0.05)
    motor: MotorConfig = dc.field(default_factory=MotorConfig)
    nominal: NominalModelConfig = dc.field(default_factory=NominalModelConfig)
    observer: ObserverConfig = dc.field(default_factory=ObserverConfig)
    controller: ControllerConfig = dc.field(default_factory=ControllerConfig)
    operator: OperatorConfig = dc.field(default_factory=OperatorConfig)

    def validate(self):
        check_scalar("time_step", self.time_step, positive=True)
        check_scalar("control_period", self.control_period, positive=True)
        ratio = self.control_period / self.time_step
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError("control_period must be a whole multiple of time_step")
        delay = self.controller.communication_delay / self.control_period
        if abs(delay - round(delay)) > 1e-6:
            raise ConfigError("controller.communication_delay must be a whole multiple of control_period")
        if self.discrete_contact_approximation not in ("sap", "similar", "lagged"):
            raise ConfigError(
                "discrete_contact_approximation must be 'sap', 'similar' or 'lagged' (the gripper's "
                f"coupler constraint needs a SAP-family solver), got {self.discrete_contact_approximation!r}"
            )
        for name in ("leader_base", "follower_base", "view_position", "view_target"):
            base = getattr(self, name)
            if len(base) != 3:
                raise ConfigError(f"{name} needs 3 values (x, y, z), got {len(base)}")
            for value in base:
                check_scalar(name, value)
        check_per_joint("initial_positions", self.initial_positions)
        for part in (self.motor, self.nominal, self.observer, self.controller, self.operator):
            part.validate()


@dc.dataclass
class CameraConfig(Validated):
    """The two cameras (DESIGN.md): "overhead", fixed in the world, and "gripper", on the follower's wrist.

    Each pose is an eye position, a point it looks at and an up direction, all in the camera's
    parent frame: the world for "overhead" (the follower's base is the origin, the table top is
    z = 0), the follower's ``link5`` body for "gripper" (+x runs along the gripper, the fingertips
    are 0.08-0.13 m out; +z is the gripper's top side at the zero pose). Both cameras share one
    image size, as the policy stacks their images.
    """

    # Image size, pixels (H × W; the Bi-ACT paper records 360 × 640).
    height: int = 360
    width: int = 640
    # Vertical field of view, degrees (a 45° webcam at 640 × 360 sees ≈ 74° across).
    overhead_fov_y_deg: float = 45.0
    # The wrist camera is wide so that both fingers and what lies between them stay in view.
    gripper_fov_y_deg: float = 60.0
    # Overhead: high in front of the follower and to its side (−y, away from the leader), looking
    # down ≈ 37° at it and its workspace: a three-quarter view that shows the gripper's height as
    # well as its place on the table.
    overhead_position: list[float] = vector(0.55, -0.40, 0.50)
    overhead_target: list[float] = vector(0.17, 0.02, 0.07)
    overhead_up: list[float] = vector(0.0, 0.0, 1.0)
    # Gripper: above the wrist's front end, looking down (≈ 38°) past the fingers toward their tips.
    gripper_position: list[float] = vector(0.06, 0.0, 0.05)
    gripper_target: list[float] = vector(0.15, 0.0, -0.02)
    gripper_up: list[float] = vector(0.0, 0.0, 1.0)
    # Clipping planes, m: nothing nearer or farther is drawn.
    near: float = 0.01
    far: float = 3.0
    # In the lab the leader stands before the operator, out of the follower's cameras; here it
    # shares the table, so by default it is left out of the rendered scene (the policy, which
    # replaces the leader, must not learn from an image of it).
    show_leader: bool = False

    def validate(self):
        for name in ("height", "width"):
            check_positive_int(f"cameras.{name}", getattr(self, name))
        for name in ("overhead_fov_y_deg", "gripper_fov_y_deg"):
            value = getattr(self, name)
            check_scalar(f"cameras.{name}", value, positive=True)
            if value >= 180:
                raise ConfigError(f"cameras.{name} must be < 180 degrees, got {value}")
        for camera in ("overhead", "gripper"):
            vectors = {}
            for part in ("position", "target", "up"):
                name = f"{camera}_{part}"
                vector = getattr(self, name)
                if len(vector) != 3:
                    raise ConfigError(f"cameras.{name} needs 3 values (x, y, z), got {len(vector)}")
                for value in vector:
                    check_scalar(f"cameras.{name}", value)
                vectors[part] = vector
            view = [t - p for t, p in zip(vectors["target"], vectors["position"], strict=True)]
            up = vectors["up"]
            cross = (
                view[1] * up[2] - view[2] * up[1],
                view[2] * up[0] - view[0] * up[2],
                view[0] * up[1] - view[1] * up[0],
            )
            view_norm, up_norm = math.hypot(*view), math.hypot(*up)
            if view_norm < 1e-6 or up_norm < 1e-9:
                raise ConfigError(f"cameras.{camera}: the target must differ from the position and up must be nonzero")
            if math.hypot(*cross) < 1e-6 * view_norm * up_norm:
                raise ConfigError(f"cameras.{camera}_up must not be parallel to the viewing direction")
        check_scalar("cameras.near", self.near, positive=True)
        check_scalar("cameras.far", self.far, positive=True)
        if self.far <= self.near:
            raise ConfigError(f"cameras.far ({self.far}) must exceed cameras.near ({self.near})")


# The rendering scene's ceiling light: its direction in the world (from above, slightly behind
# the follower) and intensity; each camera also carries a weaker headlight.
CEILING_LIGHT_DIRECTION = (0.2, 0.3, -1.0)
CEILING_LIGHT_INTENSITY, HEADLIGHT_INTENSITY = 0.8, 0.4
# The most distractors a trial takes: what the table's distractor area (a strip beside the stand,
# biact_drake.tasks.disturbances) holds at their spacing when their places are drawn at random.
MAX_DISTRACTORS = 5


@dc.dataclass
class PerturbationConfig(Validated):
    """Changes to an evaluation trial for robustness studies; every default changes nothing.

    Each field changes only what it names: the lights, cameras and object colour only the rendered
    images, the object's offset and mass only the object, the torque noise only the τ̂ the policy
    reads, the nudge only the stand and the object on it (during the approach), the distractors
    only what else lies on the table. The communication delay is the controller's
    (``controller.communication_delay``).
    """

    # Multiplies the intensity of every light of the rendering scene.
    light_scale: float = 1.0
    # The ceiling light's direction (world; need not be unit length).
    light_direction: list[float] = vector(*CEILING_LIGHT_DIRECTION)
    # Added to both cameras' positions and targets (m, in each camera's parent frame).
    camera_offset: list[float] = vector(0.0, 0.0, 0.0)
    # Added to the object's start position on the stand (m, world x and y).
    object_offset: list[float] = vector(0.0, 0.0)
    # Multiplies the mass (and inertia) of every body of the object.
    object_mass_scale: float = 1.0
    # The object's colour in the cameras' images (R, G, B in [0, 1]; None: its own). The physics and
    # Meshcat are unchanged: a probe of whether a policy tells the objects apart by colour.
    object_color: list[float] | None = None
    # Standard deviation (N·m) of Gaussian noise added, per policy step, to the τ̂ the policy reads.
    torque_noise: float = 0.0
    noise_seed: int = 0
    # A nudge during the approach: the object moved this far (mm) with its stand, in a direction
    # and at a moment drawn from the trial's seed (biact_drake.tasks.disturbances).
    nudge_mm: float = 0.0
    # How many of the other objects rest on the table, away from the stand (drawn from the seed).
    distractors: int = 0

    def validate(self):
        check_scalar("perturbation.light_scale", self.light_scale, nonnegative=True)
        for name, size in (("light_direction", 3), ("camera_offset", 3), ("object_offset", 2)):
            vector = getattr(self, name)
            if len(vector) != size:
                raise ConfigError(f"perturbation.{name} needs {size} values, got {len(vector)}")
            for value in vector:
                check_scalar(f"perturbation.{name}", value)
        if math.hypot(*self.light_direction) < 1e-9:
            raise ConfigError("perturbation.light_direction must be nonzero")
        check_scalar("perturbation.object_mass_scale", self.object_mass_scale, positive=True)
        if self.object_color is not None:
            if len(self.object_color) != 3:
                raise ConfigError(f"perturbation.object_color needs 3 values (R, G, B), got {len(self.object_color)}")
            for value in self.object_color:
                check_number("perturbation.object_color", value, low=0.0, high=1.0)
        check_scalar("perturbation.torque_noise", self.torque_noise, nonnegative=True)
        if not isinstance(self.noise_seed, int):
            raise ConfigError(f"perturbation.noise_seed must be an integer, got {self.noise_seed!r}")
        check_number("perturbation.nudge_mm", self.nudge_mm, low=0.0, high=100.0)
        if (
            isinstance(self.distractors, bool)
            or not isinstance(self.distractors, int)
            or not 0 <= self.distractors <= MAX_DISTRACTORS
        ):
            raise ConfigError(
                f"perturbation.distractors must be a whole number in 0..{MAX_DISTRACTORS} (the most the table's"
                f" distractor area holds), got {self.distractors!r}"
            )

    @property
    def is_neutral(self) -> bool:
        return self == PerturbationConfig()


def load_station_config(filename: str | Path | None = None, *, data: str | None = None) -> StationConfig:
    """Loads a StationConfig from a YAML file or string (unknown keys are errors) and validates it."""
    return load_config(StationConfig, filename, data=data)
