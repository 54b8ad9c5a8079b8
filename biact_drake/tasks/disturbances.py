"""Two changes to a task's scene for robustness studies, each changing only what it names: a nudge
(the object moved with its stand during the approach, as a person bumping the stand would move
it) and distractors (other objects of the nine on the table, away from the stand).

Both are seeded by the trial's seed, so a trial is the same every time it runs, and both leave
the scene exactly as it was at 0 (no stand joint, no extra body).

**The nudge.** The stand, welded to the table otherwise, slides on a planar joint (x, y, yaw) a
tenth of a millimetre above the table top (so it never rubs on it); a stiff PD on the joint
(C++ primitives: a trajectory source and a gain) holds it where a minimum-jerk path puts it:
still, then moved ``distance`` in a seeded direction over :data:`NUDGE_SECONDS`, starting at a
seeded moment in :data:`NUDGE_WINDOW` (the policy's approach, before it descends onto the object;
the demonstrations reach above the object at ≈ 1.5 s), then still again. The object rides on the
stand's pins.

**Distractors.** ``count`` (at most :data:`~biact_drake.station.config.MAX_DISTRACTORS`) of the
other eight objects, drawn by the seed, rest on the table at seeded places in
:data:`DISTRACTOR_AREA` (past the stand and the circle from the follower, clear of the carry
between them and of the overhead camera's view of the stand), at least
:data:`DISTRACTOR_SPACING` apart. The judges read the task's object only.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, PlanarJoint
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import MatrixGain, Multiplexer, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from biact_drake.station.config import MAX_DISTRACTORS
from biact_drake.tasks.objects import OBJECTS, PAPER_OBJECTS, add_object, set_default_object_pose

STAND_JOINT = "stand_slide"
# The stand's lift off the table when it slides (m): no contact with the table top.
STAND_LIFT = 1e-4
NUDGE_WINDOW = (0.5, 1.2)  # s: when a nudge starts
NUDGE_SECONDS = 0.4  # how long it lasts
# The stand's PD (per unit mass of the stand's default 1 kg): ω_n ≈ 60 rad/s, critically damped.
NUDGE_STIFFNESS, NUDGE_DAMPING = 3600.0, 120.0
DISTRACTOR_AREA = ((0.21, 0.27), (-0.06, 0.24))  # x, y on the table (m)
DISTRACTOR_SPACING = 0.07
# Places drawn one after another can leave no room for the next (the strip is narrower than the
# spacing): the draw then starts over, from the generator as it stands, up to this many times.
# For MAX_DISTRACTORS two draws in five fit (the first draws of 121 seeds of 300, when it was set).
DISTRACTOR_DRAWS = 200
# Offsets from the trial's seed, so that the two draw independent numbers.
_NUDGE_STREAM, _DISTRACTOR_STREAM = 7001, 7002


def mount_stand(plant: MultibodyPlant, stand_instance, xy, *, movable: bool) -> None:
    """The pick stand at ``xy`` on the table: welded, or on its sliding joint (for a nudge)."""
    frame = plant.GetFrameByName("stand", stand_instance)
    if not movable:
        plant.WeldFrames(plant.world_frame(), frame, RigidTransform([*xy, 0.0]))
        return
    rail = plant.AddFrame(FixedOffsetFrame("stand_rail", plant.world_frame(), RigidTransform([0.0, 0.0, STAND_LIFT])))
    joint = plant.AddJoint(PlanarJoint(STAND_JOINT, rail, frame, damping=[0.0, 0.0, 0.0]))
    joint.set_default_translation(np.asarray(xy, dtype=float))


def nudge_path(distance_m: float, seed: int, start_xy) -> tuple[PiecewisePolynomial, float, np.ndarray]:
    """The stand's path (x, y, yaw and their rates, 6 × t) for a nudge of ``distance_m``; returns
    (path, start time, direction)."""
    rng = np.random.default_rng(seed + _NUDGE_STREAM)
    start = rng.uniform(*NUDGE_WINDOW)
    angle = rng.uniform(-np.pi, np.pi)
    direction = np.array([np.cos(angle), np.sin(angle)])
    s = np.linspace(0.0, 1.0, 41)
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum jerk, 0 → 1
    rate = (30 * s**2 - 60 * s**3 + 30 * s**4) / NUDGE_SECONDS
    times = np.concatenate([[0.0], start + s * NUDGE_SECONDS, [1e3]])
    xy = np.asarray(start_xy, float)[:, None] + direction[:, None] * distance_m * shape
    v = direction[:, None] * distance_m * rate
    values = np.zeros((6, len(times)))
    values[:2, 0], values[:2, 1:-1], values[:2, -1] = xy[:, 0], xy, xy[:, -1]
    values[3:5, 1:-1] = v
    return PiecewisePolynomial.FirstOrderHold(times, values), float(start), direction


class NudgeForces(Diagram):
    """The stand's PD toward its nudge path: generalized forces on the stand's planar joint.

    .. pydrake_system::

        name: NudgeForces
        input_ports:
        - plant_state
        output_ports:
        - generalized_force
    """

    def __init__(self, plant: MultibodyPlant, path: PiecewisePolynomial):
        super().__init__()
        joint = plant.GetJointByName(STAND_JOINT)
        nq, nv = plant.num_positions(), plant.num_velocities()
        q, v = joint.position_start(), joint.velocity_start()
        mass = 1.0  # the stand's SDF gives no inertial: Drake's default
        # force = K (q_d − q) + D (v_d − v), on the joint's three dofs; [desired (6), state (nq+nv)].
        gain = np.zeros((nv, 6 + nq + nv))
        for k in range(3):
            gain[v + k, k] = mass * NUDGE_STIFFNESS
            gain[v + k, 3 + k] = mass * NUDGE_DAMPING
            gain[v + k, 6 + q + k] = -mass * NUDGE_STIFFNESS
            gain[v + k, 6 + nq + v + k] = -mass * NUDGE_DAMPING
        builder = DiagramBuilder()
        desired = builder.AddNamedSystem("nudge_path", TrajectorySource(path))
        inputs = builder.AddNamedSystem("nudge_inputs", Multiplexer([6, nq + nv]))
        pd = builder.AddNamedSystem("nudge_pd", MatrixGain(gain))
        builder.Connect(desired.get_output_port(), inputs.get_input_port(0))
        builder.Connect(inputs.get_output_port(), pd.get_input_port())
        builder.ExportInput(inputs.get_input_port(1), "plant_state")
        builder.ExportOutput(pd.get_output_port(), "generalized_force")
        builder.BuildInto(self)


def distractor_placements(target: str, count: int, seed: int) -> list[tuple[str, RigidTransform]]:
    """Which other objects, and where on the table, for ``count`` distractors (seeded)."""
    if not 0 <= count <= MAX_DISTRACTORS:
        raise ValueError(f"distractors must be within 0..{MAX_DISTRACTORS}, got {count}")
    rng = np.random.default_rng(seed + _DISTRACTOR_STREAM)
    others = [name for name in PAPER_OBJECTS if name != target]
    names = list(rng.choice(others, size=count, replace=False)) if count else []
    for _ in range(DISTRACTOR_DRAWS):
        placements = _draw_placements(rng, names)
        if placements is not None:
            return placements
    raise RuntimeError(f"no room for {count} distractors in {DISTRACTOR_DRAWS} draws (seed {seed})")


def _draw_placements(rng: np.random.Generator, names: list[str]) -> list[tuple[str, RigidTransform]] | None:
    """One draw of a place and a yaw for each name in turn, each place at least the spacing from the
    earlier ones; None where one finds no room in 1000 tries."""
    (x0, x1), (y0, y1) = DISTRACTOR_AREA
    placed: list[np.ndarray] = []
    out = []
    for name in names:
        for _ in range(1000):
            xy = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            if all(np.linalg.norm(xy - p) >= DISTRACTOR_SPACING for p in placed):
                break
        else:
            return None
        placed.append(xy)
        pose = RigidTransform(RollPitchYaw(0, 0, rng.uniform(-np.pi, np.pi)), [*xy, OBJECTS[name].rest_height + 0.001])
        out.append((str(name), pose))
    return out


def with_distractors(scene, target: str, count: int, seed: int):
    """``scene`` (a scene hook) with ``count`` distractor objects added after it."""
    if count == 0:
        return scene
    placements = distractor_placements(target, count, seed)

    def hook(plant: MultibodyPlant, parser: Parser) -> None:
        scene(plant, parser)
        for name, pose in placements:
            add_object(plant, parser, name)
            set_default_object_pose(plant, name, pose)

    return hook


def combined_forces(*makers):
    """One ``scene_forces`` maker from several (each plant → a system with ``plant_state`` in and
    ``generalized_force`` out), their forces summed; None when there are none."""
    makers = [m for m in makers if m is not None]
    if len(makers) <= 1:
        return makers[0] if makers else None

    def make(plant: MultibodyPlant):
        from pydrake.systems.primitives import Adder

        builder = DiagramBuilder()
        adder = builder.AddNamedSystem("forces_sum", Adder(len(makers), plant.num_velocities()))
        parts = []
        for k, maker in enumerate(makers):
            part = builder.AddNamedSystem(f"forces_{k}", maker(plant))
            parts.append(part)
            builder.Connect(part.GetOutputPort("generalized_force"), adder.get_input_port(k))
        builder.ExportInput(parts[0].GetInputPort("plant_state"), "plant_state")
        for part in parts[1:]:
            builder.ConnectInput("plant_state", part.GetInputPort("plant_state"))
        builder.ExportOutput(adder.get_output_port(), "generalized_force")
        return builder.Build()

    return make
