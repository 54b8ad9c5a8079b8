"""The bilateral station's behaviour, each check also run with the part it checks broken."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from biact_drake.config import NUM_JOINTS, StationConfig
from biact_drake.station import MakeBilateralStation
from biact_drake.teleop import make_scenario, run_teleop

ARM = slice(0, 4)  # judge joints 1-4; the gripper is reported but not judged
n = NUM_JOINTS


def broken(config: StationConfig, part: str) -> StationConfig:
    config = dc.replace(
        config,
        observer=dc.replace(config.observer),
        controller=dc.replace(config.controller),
    )
    if part == "force channel off":
        config.controller.force_gain = [0.0] * n
    elif part == "DOB off":
        config.observer.disturbance_observer = False
    elif part == "RFOB without gravity compensation":
        config.observer.gravity_compensation = False
    else:
        raise ValueError(part)
    return config


# ---------------------------------------------------------------------------------------------
# Rates


def test_control_blocks_update_exactly_1000_times_per_second():
    diagram = MakeBilateralStation(StationConfig(), operator_plan=make_scenario("free", StationConfig()).plan)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(1.0)
    context = simulator.get_context()
    observer, controller = diagram.GetSubsystemByName("observer"), diagram.GetSubsystemByName("controller")

    def counts():
        return {**observer.update_counts(context), "controller": controller.update_count(context)}

    assert counts() == {"velocity": 1000, "force_observers": 1000, "controller": 1000}
    simulator.AdvanceTo(2.5)
    assert counts() == {"velocity": 2500, "force_observers": 2500, "controller": 2500}


# ---------------------------------------------------------------------------------------------
# DOB: a known torque step on the follower's waist


def run_disturbance_step(config: StationConfig, torque: float = 0.5, step_time: float = 0.5, duration: float = 3.0):
    """Hands-off teleop; from ``step_time`` a constant ``torque`` acts on the follower's waist."""
    plan = make_scenario("free", config).plan  # held at its first waypoint: the operator holds still
    hold = dc.replace(plan, times=[10.0], positions=[config.initial_positions])
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeBilateralStation(config, operator_plan=hold, disturbance_input=True))
    values = np.zeros((2 * n, 3))
    values[n + 0, 1:] = torque  # follower waist (the second arm's first motor)
    step = PiecewisePolynomial.ZeroOrderHold([0.0, step_time, duration + 1.0], values)
    source = builder.AddSystem(TrajectorySource(step))
    builder.Connect(source.get_output_port(), station.GetInputPort("disturbance_torque"))
    log = LogVectorOutput(station.GetOutputPort("follower_disturbance"), builder, config.control_period)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(duration)
    data = log.FindLog(simulator.get_context())
    return data.sample_times(), data.data().T


def dob_estimate_error(config: StationConfig) -> float:
    """Relative error of the DOB's change (1 s settled windows) against the injected 0.5 N·m.

    τ̂_dis estimates the torque the motor must add (DESIGN.md), so an external +0.5 N·m shows
    as a change of −0.5 N·m.
    """
    times, disturbance = run_disturbance_step(config)
    before = disturbance[times < 0.5, 0].mean()
    after = disturbance[(times >= 1.5) & (times < 2.5), 0].mean()
    return abs((after - before) - (-0.5)) / 0.5


def test_dob_sees_an_injected_waist_torque():
    assert dob_estimate_error(StationConfig()) <= 0.05


def test_dob_check_fails_with_dob_off():
    assert dob_estimate_error(broken(StationConfig(), "DOB off")) > 0.05


def test_dob_check_fails_with_a_dob_too_slow_to_settle():
    config = StationConfig()
    config.observer.dob_cutoff = 0.3  # rad/s: a 3 s time constant, longer than the window allows
    assert dob_estimate_error(config) > 0.05


# ---------------------------------------------------------------------------------------------
# RFOB and the contact demonstration


@pytest.fixture(scope="module")
def contact_run():
    return run_teleop("contact")


def rfob_relative_error(run) -> tuple[float, float]:
    """(‖mean τ̂_f + mean τ_c‖ / ‖mean τ_c‖ over joints 1-4, ‖mean τ_c‖) over the settled window.

    τ̂_res is the reaction torque (what the arm exerts), the negative of the contact's
    generalized force on the joints.
    """
    settled = run.times >= run.scenario.settled_after
    estimate = run.signals["follower_state"][settled, 2 * n : 3 * n][:, ARM].mean(axis=0)
    contact = run.signals["follower_contact_torque"][settled][:, ARM].mean(axis=0)
    return float(np.linalg.norm(estimate + contact) / np.linalg.norm(contact)), float(np.linalg.norm(contact))


def test_contact_window_is_long_enough(contact_run):
    assert contact_run.times[-1] - contact_run.scenario.settled_after >= 1.0


def test_rfob_matches_true_contact_torque(contact_run):
    error, contact = rfob_relative_error(contact_run)
    assert contact >= 0.3
    assert error <= 0.10


def test_rfob_check_fails_without_gravity_compensation():
    run = run_teleop("contact", broken(StationConfig(), "RFOB without gravity compensation"))
    error, _ = rfob_relative_error(run)
    assert error > 0.10


def contact_force_figures(run):
    summary = run.summary()
    return (
        np.abs(summary["force_sum_mean_nm"])[ARM],
        np.asarray(summary["true_force_sum_rms_nm"])[ARM],
        summary["max_current_ratio"],
    )


def test_contact_action_reaction(contact_run):
    estimate_sum, true_sum, current = contact_force_figures(contact_run)
    assert np.all(estimate_sum <= 0.02), estimate_sum
    assert np.all(true_sum <= 0.08), true_sum
    assert current < 0.9  # the controller's own clamp would stop it at 3.0 / 3.2 = 0.94


def test_contact_check_fails_with_force_channel_off():
    run = run_teleop("contact", broken(StationConfig(), "force channel off"))
    estimate_sum, true_sum, _ = contact_force_figures(run)
    assert np.any(estimate_sum > 0.02) or np.any(true_sum > 0.08)


# ---------------------------------------------------------------------------------------------
# Free motion


def free_motion_figures(config: StationConfig):
    summary = run_teleop("free", config).summary()
    return np.asarray(summary["tracking_rms_rad"])[ARM], np.asarray(summary["leader_target_rms_rad"])[ARM]


def test_free_motion_tracking():
    tracking, target = free_motion_figures(StationConfig())
    assert np.all(tracking <= 0.005), tracking
    assert np.all(target <= 0.05), target


def test_free_motion_check_fails_with_dob_off():
    tracking, target = free_motion_figures(broken(StationConfig(), "DOB off"))
    assert np.any(tracking > 0.005) or np.any(target > 0.05)


# ---------------------------------------------------------------------------------------------
# No operator input


def test_arms_stay_still_without_operator_input():
    config = StationConfig()
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeBilateralStation(config, operator_plan=None))
    logs = {
        arm: LogVectorOutput(station.GetOutputPort(f"{arm}_state"), builder, 0.001) for arm in ("leader", "follower")
    }
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(2.0)
    start = np.asarray(config.initial_positions)
    for arm, log in logs.items():
        theta = log.FindLog(simulator.get_context()).data()[:n].T
        drift = np.abs(theta - start).max()
        assert drift < 0.005, (arm, drift)  # a few encoder counts


def test_meshcat_shows_both_arms_and_records():
    from pydrake.geometry import Meshcat

    meshcat = Meshcat()
    run_teleop("free", duration=0.2, meshcat=meshcat, record_html=True)
    for path in ("leader/link3", "follower/link3", "table"):
        assert meshcat.HasPath(f"/drake/station/{path}"), path
