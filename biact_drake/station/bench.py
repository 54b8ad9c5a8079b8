"""The station's benchmark (a command, not a test: it prints figures measured in one run), and the
step timer the other layers' benchmarks share."""

from __future__ import annotations

import time

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from biact_drake.station.builders import MakeBilateralStation
from biact_drake.station.config import StationConfig
from biact_drake.station.plant import AddStationPlant
from biact_drake.station.scenarios import make_scenario


def time_per_step(diagram, duration: float, time_step: float, warmup: float = 0.2, on_warm=None) -> float:
    """Wall seconds per simulated step of ``diagram`` over ``duration`` s after a ``warmup``;
    ``on_warm()``, if given, is called between the two (to start a timer of its own there)."""
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(warmup)
    if on_warm is not None:
        on_warm()
    start = time.perf_counter()
    simulator.AdvanceTo(warmup + duration)
    return (time.perf_counter() - start) / (duration / time_step)


def bench_station(config: StationConfig | None = None, duration: float = 4.0) -> dict:
    """Step time of the teleoperation diagram vs the bare plant doing the same motion.

    (b) is the full station running the free-motion demonstration. (a) is the plant alone (same
    arms, table and contacts, no motors, observers, controller or operator), driven open loop by
    the actuation and hand forces recorded from (b), so both integrate the same motion.
    """
    config = config or StationConfig()
    scenario = make_scenario("free", config)
    plan, scene = scenario.plan, scenario.scene
    h = config.time_step
    total = 0.2 + duration

    station = MakeBilateralStation(config, operator_plan=plan, scene=scene)
    diagram_step = time_per_step(station, duration, h)

    # Record the plant's inputs once (untimed), then replay them on the bare plant.
    builder = DiagramBuilder()
    recorded = builder.AddSystem(MakeBilateralStation(config, operator_plan=plan, scene=scene))
    logs = [
        LogVectorOutput(recorded.GetOutputPort(name), builder, h) for name in ("actuation", "applied_generalized_force")
    ]
    recording = builder.Build()
    simulator = Simulator(recording)
    simulator.AdvanceTo(total + h)
    context = simulator.get_context()

    builder = DiagramBuilder()
    plant, _, _ = AddStationPlant(builder, config, scene)
    inputs = (plant.get_actuation_input_port(), plant.get_applied_generalized_force_input_port())
    for log, port in zip(logs, inputs, strict=True):
        data = log.FindLog(context)
        source = builder.AddSystem(
            TrajectorySource(PiecewisePolynomial.ZeroOrderHold(data.sample_times(), data.data()))
        )
        builder.Connect(source.get_output_port(), port)
    plant_step = time_per_step(builder.Build(), duration, h)
    return {
        "plant_step_us": plant_step * 1e6,
        "diagram_step_us": diagram_step * 1e6,
        "ratio": diagram_step / plant_step,
        "real_time_factor": h / diagram_step,
        "duration_s": duration,
    }
