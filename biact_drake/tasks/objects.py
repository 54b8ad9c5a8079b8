"""The nine objects of the Bi-ACT paper's pick-and-place table, as Drake models.

One table of numbers (:data:`OBJECTS`): the paper's size, weight and hardness, plus what the
simulation needs to make them behave so: a compliant point-contact stiffness and dissipation per
object (soft objects compress under the grip; hydroelastic contact would cost ≈ 1 ms per step
here), an internal mass on a damped spring (two prismatic joints) for the liquid-filled jars, and
a cluster of lobes for the irregular bell pepper. The SDF is generated from the table, so each
number lives in one place.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, PrismaticSpring, QuaternionFloatingJoint, SpatialInertia

# Point-contact stiffness (N/m) per hardness class; the finger pads are far stiffer, so the
# object's compliance is what the grip feels.
# The bell pepper: a core of this share of the radius, four lobes (dx, dy, dz, size) × radius,
# uneven in size and height, that reach out to about the full diameter, and a flat base disc
# (radius, thickness, centre height) × radius that it stands on, clear of the core, so that it
# neither rolls nor rocks between two supports.
LOBED_CORE = 0.75
LOBES = ((0.55, 0.0, 0.10, 0.45), (-0.50, 0.30, 0.05, 0.45), (0.0, -0.55, 0.15, 0.42), (-0.10, 0.55, 0.20, 0.40))
LOBED_BASE = (0.45, 0.15, -0.80)
LOBED_FOOT = LOBED_BASE[1] / 2 - LOBED_BASE[2]
HARDNESS_STIFFNESS = {"very soft": 800.0, "soft": 1500.0, "medium": 4000.0, "hard-ish": 8000.0, "very hard": 30000.0}
# Rolling resistance, the same for every object: a viscous torque −d·ω on the object's rotation
# (its free joint's angular damping, N·m·s). Drake's contact has no rolling resistance, so without
# it a released ball rolls at a constant 1-2 cm/s until the rim stops it. With d = 1e-4 a rolling
# ball's speed decays with a time constant of m·(1 + 2/5)·r²/d: 0.02 s for the foam ball, 0.5 s for
# the softball, the heaviest ball. In the air the torque is too small to matter (< 1e-4 N·m).
ROLLING_DAMPING = 1e-4


@dc.dataclass(frozen=True)
class ObjectSpec:
    name: str
    shape: str  # "sphere", "cylinder" or "lobed"
    diameter: float  # m, the width the gripper closes on
    mass: float  # kg
    hardness: str  # a HARDNESS_STIFFNESS key
    height: float = 0.0  # m, cylinders only
    liquid_fraction: float = 0.0  # share of the mass that sloshes
    trained: bool = False  # one of the two objects the paper trained on
    friction: float = 0.8  # the surface's Coulomb friction (static = dynamic)
    # N: the squeeze between the pads above which the object is crushed (None: it never is);
    # judged from the simulator's contact forces (tasks.grip_by_feel), not felt by the physics.
    crush_force: float | None = None

    @property
    def stiffness(self) -> float:
        return HARDNESS_STIFFNESS[self.hardness]

    @property
    def rest_height(self) -> float:
        """Vertical extent below the object's frame origin (its centre) to its lowest point."""
        if self.shape == "cylinder":
            return self.height / 2
        return (LOBED_FOOT if self.shape == "lobed" else 1.0) * self.diameter / 2


OBJECTS = {
    spec.name: spec
    for spec in (
        ObjectSpec("foam_ball", "sphere", 0.040, 0.003, "hard-ish", trained=True),
        ObjectSpec("softball", "sphere", 0.066, 0.030, "very soft", trained=True),
        ObjectSpec("table_tennis_ball", "sphere", 0.040, 0.002, "very hard"),
        ObjectSpec("eye_cream_jar", "cylinder", 0.040, 0.024, "very hard", height=0.035, liquid_fraction=0.6),
        ObjectSpec("canele", "cylinder", 0.050, 0.086, "soft", height=0.045),
        ObjectSpec("soccer_ball", "sphere", 0.061, 0.021, "soft"),
        ObjectSpec("honey_bottle", "cylinder", 0.040, 0.079, "very hard", height=0.050),
        ObjectSpec("bell_pepper", "lobed", 0.049, 0.015, "very hard"),
        ObjectSpec("glue_jar", "cylinder", 0.045, 0.063, "medium", height=0.045, liquid_fraction=0.5),
    )
}
TRAINED_OBJECTS = tuple(name for name, spec in OBJECTS.items() if spec.trained)
# The paper's nine, in its table's order: what "all" means for an evaluation. OBJECTS also holds
# whatever a task or a script adds with register_object.
PAPER_OBJECTS = tuple(OBJECTS)

_COLORS = {
    "foam_ball": "0.95 0.85 0.2",
    "softball": "0.95 0.95 0.9",
    "table_tennis_ball": "1.0 0.55 0.1",
    "eye_cream_jar": "0.8 0.8 0.95",
    "canele": "0.55 0.3 0.1",
    "soccer_ball": "0.2 0.2 0.2",
    "honey_bottle": "0.9 0.65 0.1",
    "bell_pepper": "0.85 0.1 0.1",
    "glue_jar": "0.3 0.6 0.9",
}


def register_object(spec: ObjectSpec, color: tuple[float, float, float]) -> ObjectSpec:
    """Adds an object to :data:`OBJECTS` (with its colour, R, G, B in [0, 1]), so that scenes,
    scripted demonstrations, judges and evaluations take it by name like the nine; the same spec
    again is a no-op, another one under a taken name an error."""
    if spec.name in OBJECTS:
        if OBJECTS[spec.name] != spec:
            raise ValueError(f"an object named {spec.name!r} exists already, with other properties")
        return spec
    if spec.shape not in ("sphere", "cylinder", "lobed"):
        raise ValueError(f"an object's shape is sphere, cylinder or lobed, got {spec.shape!r}")
    if spec.hardness not in HARDNESS_STIFFNESS:
        raise ValueError(f"an object's hardness is one of {', '.join(HARDNESS_STIFFNESS)}, got {spec.hardness!r}")
    if not (spec.diameter > 0 and spec.mass > 0 and 0 <= spec.liquid_fraction < 1):
        raise ValueError(f"{spec.name}: diameter and mass must be > 0 and liquid_fraction in [0, 1)")
    if not spec.friction > 0 or (spec.crush_force is not None and not spec.crush_force > 0):
        raise ValueError(f"{spec.name}: friction and crush_force (when given) must be > 0")
    if len(color) != 3 or not all(0 <= c <= 1 for c in color):
        raise ValueError(f"{spec.name}: a colour is three numbers in [0, 1], got {color!r}")
    OBJECTS[spec.name] = spec
    _COLORS[spec.name] = " ".join(f"{c:g}" for c in color)
    return spec


def _proximity(spec: ObjectSpec) -> str:
    return f"""<drake:proximity_properties>
          <drake:point_contact_stiffness>{spec.stiffness}</drake:point_contact_stiffness>
          <drake:hunt_crossley_dissipation>3.0</drake:hunt_crossley_dissipation>
          <drake:mu_dynamic>{spec.friction}</drake:mu_dynamic>
          <drake:mu_static>{spec.friction}</drake:mu_static>
        </drake:proximity_properties>"""


def _inertia(mass: float, ixx: float, iyy: float, izz: float) -> str:
    return (
        f"<inertial><mass>{mass}</mass><inertia><ixx>{ixx}</ixx><iyy>{iyy}</iyy><izz>{izz}</izz>"
        "<ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia></inertial>"
    )


def _shell_geometry(spec: ObjectSpec) -> list[tuple[str, str]]:
    """(pose, geometry) pairs of the object's collision and visual shapes."""
    r = spec.diameter / 2
    if spec.shape == "sphere":
        return [("0 0 0 0 0 0", f"<sphere><radius>{r}</radius></sphere>")]
    if spec.shape == "cylinder":
        return [("0 0 0 0 0 0", f"<cylinder><radius>{r}</radius><length>{spec.height}</length></cylinder>")]
    base_radius, base_thickness, base_z = (v * r for v in LOBED_BASE)
    shapes = [
        ("0 0 0 0 0 0", f"<sphere><radius>{LOBED_CORE * r}</radius></sphere>"),
        (
            f"0 0 {base_z} 0 0 0",
            f"<cylinder><radius>{base_radius}</radius><length>{base_thickness}</length></cylinder>",
        ),
    ]
    for dx, dy, dz, size in LOBES:
        shapes.append((f"{dx * r} {dy * r} {dz * r} 0 0 0", f"<sphere><radius>{size * r}</radius></sphere>"))
    return shapes


def object_sdf(spec: ObjectSpec) -> str:
    """SDF text of one object: a free body, and for liquid ones an inner mass on two springs."""
    r = spec.diameter / 2
    shell_mass = spec.mass * (1.0 - spec.liquid_fraction)
    if spec.shape == "cylinder":
        i_xy = shell_mass * (3 * r**2 + spec.height**2) / 12
        inertia = _inertia(shell_mass, i_xy, i_xy, shell_mass * r**2 / 2)
    else:
        i = 0.4 * shell_mass * r**2
        inertia = _inertia(shell_mass, i, i, i)
    geometry = "".join(
        f"""<collision name="shape{k}"><pose>{pose}</pose><geometry>{shape}</geometry>{_proximity(spec)}</collision>
        <visual name="shape{k}"><pose>{pose}</pose><geometry>{shape}</geometry>
          <material><diffuse>{_COLORS[spec.name]} 1</diffuse></material></visual>"""
        for k, (pose, shape) in enumerate(_shell_geometry(spec))
    )
    liquid = ""
    if spec.liquid_fraction > 0:
        m = spec.mass * spec.liquid_fraction
        i = 0.4 * m * (0.5 * r) ** 2
        # Two prismatic joints (x, y of the shell) through a light carrier; springs are added in
        # code (PrismaticSpring), damping here; ±6 mm of travel.
        liquid = f"""
    <link name="carrier">{_inertia(1e-4, 1e-9, 1e-9, 1e-9)}</link>
    <link name="liquid">{_inertia(m, i, i, i)}</link>
    <joint name="slosh_x" type="prismatic"><parent>body</parent><child>carrier</child>
      <axis><xyz>1 0 0</xyz><limit><lower>-0.006</lower><upper>0.006</upper><effort>0</effort></limit>
      <dynamics><damping>{_slosh_damping(m)}</damping></dynamics></axis></joint>
    <joint name="slosh_y" type="prismatic"><parent>carrier</parent><child>liquid</child>
      <axis><xyz>0 1 0</xyz><limit><lower>-0.006</lower><upper>0.006</upper><effort>0</effort></limit>
      <dynamics><damping>{_slosh_damping(m)}</damping></dynamics></axis></joint>"""
    return f"""<?xml version="1.0"?>
<sdf version="1.9">
  <model name="{spec.name}">
    <link name="body">{inertia}{geometry}</link>{liquid}
  </model>
</sdf>
"""


SLOSH_FREQUENCY_HZ = 3.0
SLOSH_DAMPING_RATIO = 0.15


def _slosh_stiffness(mass: float) -> float:
    return mass * (2 * np.pi * SLOSH_FREQUENCY_HZ) ** 2


def _slosh_damping(mass: float) -> float:
    return 2 * SLOSH_DAMPING_RATIO * np.sqrt(_slosh_stiffness(mass) * mass)


def check_objects(names) -> list[str]:
    """The names, if every one is one of the nine objects; else a ValueError listing them."""
    names = list(names)
    unknown = [name for name in names if name not in OBJECTS]
    if unknown or not names:
        raise ValueError(f"unknown objects {unknown}; the objects are {', '.join(OBJECTS)}")
    return names


def add_object(plant: MultibodyPlant, parser: Parser, name: str) -> ModelInstanceIndex:
    """Adds the named object as a free body with rolling resistance (:data:`ROLLING_DAMPING`) and its
    springs; :func:`set_default_object_pose` places it."""
    try:
        spec = OBJECTS[name]
    except KeyError:
        raise ValueError(f"unknown object {name!r}; the objects are {', '.join(OBJECTS)}") from None
    (instance,) = parser.AddModelsFromString(object_sdf(spec), "sdf")
    body = plant.GetBodyByName("body", instance)
    plant.AddJoint(
        QuaternionFloatingJoint(f"{name}_free", plant.world_frame(), body.body_frame(), angular_damping=ROLLING_DAMPING)
    )
    if spec.liquid_fraction > 0:
        m = spec.mass * spec.liquid_fraction
        for joint in ("slosh_x", "slosh_y"):
            plant.AddForceElement(PrismaticSpring(plant.GetJointByName(joint, instance), 0.0, _slosh_stiffness(m)))
    return instance


def object_body(plant: MultibodyPlant, name: str):
    return plant.GetBodyByName("body", plant.GetModelInstanceByName(name))


def set_default_object_pose(plant: MultibodyPlant, name: str, X_WO) -> None:
    """Where the object starts (its free joint's default pose), before the plant is finalized."""
    plant.GetJointByName(f"{name}_free", plant.GetModelInstanceByName(name)).SetDefaultPose(X_WO)


def scale_object_mass(plant: MultibodyPlant, root_context, object_name: str, scale: float) -> None:
    """Multiplies the mass and inertia of every body of the object in ``root_context`` (a context of
    the diagram that holds ``plant``); its centre of mass and shape stay."""
    context = plant.GetMyMutableContextFromRoot(root_context)
    for index in plant.GetBodyIndices(plant.GetModelInstanceByName(object_name)):
        body = plant.get_body(index)
        inertia = body.default_spatial_inertia()
        body.SetSpatialInertiaInBodyFrame(
            context, SpatialInertia(inertia.get_mass() * scale, inertia.get_com(), inertia.get_unit_inertia())
        )
