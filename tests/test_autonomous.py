"""Autonomous mode: the policy system's rates, holds and safety, the force channel, and the station."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from biact_drake.autonomy.config import ExecutionConfig
from biact_drake.autonomy.ensembler import TemporalEnsembler
from biact_drake.autonomy.station import MakeAutonomousStation
from biact_drake.autonomy.system import PolicyError
from biact_drake.core.config import ARM_STATE_SIZE, NUM_JOINTS, ConfigError
from biact_drake.station.config import CameraConfig, StationConfig
from biact_drake.tasks import get_task

SMALL_CAMERAS = CameraConfig(height=48, width=64)
HOME = np.asarray(StationConfig().initial_positions)


class ScriptedPolicy:
    """A test double: a chunk that moves the arm slowly from where the follower is, counted calls."""

    cameras = ("gripper", "overhead")

    def __init__(self, chunk_size=10, action_dim=ARM_STATE_SIZE, corrupt=None):
        self.chunk_size, self.action_dim = chunk_size, action_dim
        self.calls, self.corrupt = 0, corrupt
        self.image_shapes = set()

    def predict(self, state, images):
        self.calls += 1
        self.image_shapes |= {image.shape for image in images.values()}
        chunk = np.zeros((self.chunk_size, self.action_dim))
        chunk[:, :NUM_JOINTS] = state[:NUM_JOINTS] + 0.001 * np.arange(1, self.chunk_size + 1)[:, None]
        if self.corrupt is not None:
            chunk = self.corrupt(chunk, self.calls)
        return chunk


def _station(policy, execution=None, *, cameras=SMALL_CAMERAS, **kwargs):
    pick_place = get_task("pick_place")
    pose = pick_place.object_pose("foam_ball", 1, HOME)
    return MakeAutonomousStation(
        StationConfig(),
        policy=policy,
        execution=execution or ExecutionConfig(),
        scene=pick_place.make_scene("foam_ball", pose),
        cameras=cameras,
        **kwargs,
    )


def _run(station, seconds, *logged):
    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station)
    logs = {name: LogVectorOutput(station.GetOutputPort(name), builder, 0.001) for name in logged}
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    simulator.AdvanceTo(seconds)
    context = simulator.get_context()
    return context, {name: log.FindLog(context).data().T for name, log in logs.items()}


@pytest.mark.parametrize("mode", ["chunk", "ensemble"])
def test_rates_queries_and_renders_are_counted(mode):
    policy = ScriptedPolicy(chunk_size=10)
    station = _station(policy, ExecutionConfig(mode=mode))
    context, _ = _run(station, 1.0)  # one simulated second: updates at t = 0, …, 0.999 and 0, …, 0.99
    counts = station.GetSubsystemByName("policy").counts(context)
    # The controller computes from the observer's held estimates, updated 1000 times.
    assert station.GetSubsystemByName("observer").update_counts(context)["estimates_hold"] == 1000
    assert counts["steps"] == 100
    # Chunk mode queries at each chunk's last entry (the "next" boundary): steps 0, 9, 18, …, 99.
    assert counts["queries"] == (12 if mode == "chunk" else 100) == policy.calls
    assert counts["renders"] == counts["queries"]
    assert policy.image_shapes == {(48, 64, 3)}
    # Nothing but the policy reads the cameras, so images are rendered only when it queries.
    readers = {
        reader.get_name()
        for (reader, _), (source, port) in station.connection_map().items()
        if source.get_output_port(port).get_name() == "color_image"
    }
    assert readers == {"policy"}


def test_chunk_mode_executes_only_execute_steps_of_each_chunk():
    policy = ScriptedPolicy(chunk_size=10)
    station = _station(policy, ExecutionConfig(execute_steps=4))
    context, _ = _run(station, 0.4)
    assert station.GetSubsystemByName("policy").counts(context)["queries"] == 10


@pytest.mark.parametrize("mode", ["chunk", "ensemble"])
def test_a_stopped_policy_is_no_longer_queried_and_its_last_command_is_held(mode):
    policy = ScriptedPolicy(chunk_size=10)
    policy.cameras = ()
    station = _station(policy, ExecutionConfig(mode=mode, stop_after_s=0.2), cameras=None)
    context, logs = _run(station, 0.5, "leader_command")
    counts = station.GetSubsystemByName("policy").counts(context)
    assert counts["steps"] == 50  # every update counts; only the first 20 executed a command
    assert policy.calls == counts["queries"] == (3 if mode == "chunk" else 20)  # chunk: steps 0, 9, 18
    command = logs["leader_command"]
    # The arm still moved up to the stop (the scripted chunks creep forward) and is held from then on.
    moving, held = command[:200], command[201:]
    assert np.ptp(moving[:, :NUM_JOINTS], axis=0).max() > 1e-3
    np.testing.assert_array_equal(held[:, :NUM_JOINTS], np.tile(command[200, :NUM_JOINTS], (len(held), 1)))
    np.testing.assert_array_equal(held[:, NUM_JOINTS : 2 * NUM_JOINTS], 0.0)
    np.testing.assert_array_equal(held[:, 2 * NUM_JOINTS :], np.tile(command[200, 2 * NUM_JOINTS :], (len(held), 1)))
    with pytest.raises(ConfigError, match="stop_after_s"):
        ExecutionConfig(stop_after_s=0.0).validate()


class DonePolicy(ScriptedPolicy):
    """A scripted policy with a done head: done from policy step ``done_from`` on, at each chunk step."""

    predicts_done = True
    cameras = ()

    def __init__(self, done_from, probability=1.0, **kwargs):
        super().__init__(**kwargs)
        self.done_from, self.probability, self.queried_at = done_from, probability, []

    def predict_with_done(self, state, images):
        # Chunk mode (whole chunks, the "next" boundary) queries at steps 0, 9, 18, …; ensemble mode every step.
        step = (self.chunk_size - 1 if self.execute_steps == self.chunk_size else 1) * len(self.queried_at)
        self.queried_at.append(step)
        done = np.where(step + np.arange(self.chunk_size) >= self.done_from, self.probability, 0.0)
        return self.predict(state, images), done


@pytest.mark.parametrize("mode", ["chunk", "ensemble"])
def test_a_policy_that_predicts_done_stops_itself_once_done_stays_high(mode):
    # Done from policy step 15 on; confirmed after 0.05 s (5 steps): stopped from step 20 on.
    policy = DonePolicy(done_from=15, chunk_size=10)
    policy.execute_steps = 10 if mode == "chunk" else 1
    # The scripted arm barely moves: the done probability counts from the first step.
    execution = ExecutionConfig(mode=mode, done_confirm_s=0.05, done_after_motion_rad=0.0)
    station = _station(policy, execution, cameras=None)
    context, logs = _run(station, 0.5, "leader_command")
    system = station.GetSubsystemByName("policy")
    counts = system.counts(context)
    # Steps 15…19 read probability 1 (from the chunk, or ensembled from chunks that all agree).
    assert system.done_time(context) == pytest.approx(0.19)
    assert system.armed_time(context) == 0.0
    assert policy.calls == counts["queries"] == (3 if mode == "chunk" else 20)  # chunk: steps 0, 9, 18
    command = logs["leader_command"]
    stop = round(system.done_time(context) * 1000) + 10  # the hold's ramp reaches the last command
    held = command[stop + 1 :]
    np.testing.assert_array_equal(held[:, :NUM_JOINTS], np.tile(command[stop, :NUM_JOINTS], (len(held), 1)))
    np.testing.assert_array_equal(held[:, NUM_JOINTS : 2 * NUM_JOINTS], 0.0)


def test_a_done_probability_below_the_threshold_or_run_past_done_does_not_stop_the_policy():
    for policy, execution in (
        (DonePolicy(done_from=5, probability=0.4), ExecutionConfig(mode="ensemble", done_after_motion_rad=0.0)),
        (DonePolicy(done_from=5), ExecutionConfig(mode="ensemble", stop_when_done=False)),
    ):
        policy.execute_steps = 1
        station = _station(policy, execution, cameras=None)
        context, _ = _run(station, 0.3)
        system = station.GetSubsystemByName("policy")
        assert system.done_time(context) is None
        assert system.counts(context)["queries"] == 30
    # A NaN probability is never "done": a network that returns NaN anywhere is broken, and its chunk
    # is rejected whole in either mode (chunk mode then queries again at every step).
    for mode in ("chunk", "ensemble"):
        policy = DonePolicy(done_from=5, probability=np.nan)
        policy.execute_steps = 10 if mode == "chunk" else 1
        station = _station(policy, ExecutionConfig(mode=mode, done_after_motion_rad=0.0), cameras=None)
        context, _ = _run(station, 0.3)
        system = station.GetSubsystemByName("policy")
        assert system.done_time(context) is None
        assert system.counts(context)["rejected_chunks"] == 30
    with pytest.raises(ConfigError, match="done_threshold"):
        ExecutionConfig(done_threshold=1.5).validate()


class ReachingDonePolicy(DonePolicy):
    """Done from the first step, while its chunks drive the first joint forward at about 1 rad/s."""

    def predict(self, state, images):
        chunk = super().predict(state, images)
        chunk[:, 0] = state[0] + 0.01 * np.arange(1, self.chunk_size + 1)
        return chunk


def test_done_counts_only_once_the_follower_has_moved_from_its_start():
    # A head that says "done" from the first frame (as one that cannot tell the start from the end).
    execution = ExecutionConfig(mode="ensemble", done_confirm_s=0.05, done_after_motion_rad=0.1)
    still = DonePolicy(done_from=0, chunk_size=10)
    still.execute_steps = 1
    station = _station(still, execution, cameras=None)
    context, _ = _run(station, 0.3)
    system = station.GetSubsystemByName("policy")
    assert system.armed_time(context) is None and system.done_time(context) is None
    assert system.counts(context)["queries"] == 30  # never stopped: the arm has not left its start

    reaching = ReachingDonePolicy(done_from=0, chunk_size=10)
    reaching.execute_steps = 1
    station = _station(reaching, execution, cameras=None)
    context, logs = _run(station, 0.6, "follower_state")
    system = station.GetSubsystemByName("policy")
    armed = system.armed_time(context)
    assert armed is not None and 0.05 < armed < 0.5
    assert system.done_time(context) == pytest.approx(armed + 0.04)  # five steps high, counted from there
    # The follower had moved 0.1 rad at the step it armed, and not before.
    theta = logs["follower_state"][:, 0]
    moved = np.abs(theta - theta[0])
    assert moved[round(armed * 1000) - 15] < 0.1 <= moved[round(armed * 1000) + 1]
    with pytest.raises(ConfigError, match="done_after_motion_rad"):
        ExecutionConfig(done_after_motion_rad=-0.1).validate()


def test_first_order_hold_ramps_to_the_next_command_with_a_consistent_velocity():
    # 0.04 rad in a period: 4 rad/s, within the joints' 4.8 rad/s.
    target = np.concatenate([HOME + 0.04, np.zeros(NUM_JOINTS), np.full(NUM_JOINTS, 0.2)])

    class Step:
        chunk_size, action_dim, cameras = 5, ARM_STATE_SIZE, ()

        def predict(self, state, images):
            return np.tile(target, (5, 1))

    for hold in ("foh", "zoh"):
        station = _station(Step(), ExecutionConfig(hold=hold), cameras=None)
        _, logs = _run(station, 0.025, "leader_command")
        command = logs["leader_command"]
        if hold == "foh":
            # t = 0 … 0.01: from home to the chunk's next entry in ten equal steps, ω the line's slope.
            start = np.concatenate([HOME, np.zeros(2 * NUM_JOINTS)])
            expected = start + np.linspace(0, 1, 11)[:, None] * (target - start)
            np.testing.assert_allclose(command[:11, :NUM_JOINTS], expected[:, :NUM_JOINTS], atol=1e-12)
            np.testing.assert_allclose(command[:11, 10:], expected[:, 10:], atol=1e-12)
            np.testing.assert_allclose(command[1:10, NUM_JOINTS : 2 * NUM_JOINTS], 0.04 / 0.01, rtol=1e-9)
            np.testing.assert_allclose(command[12:], np.tile(target, (len(command) - 12, 1)), atol=1e-12)
        else:
            np.testing.assert_allclose(command[1:], np.tile(target, (len(command) - 1, 1)), atol=1e-12)


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_a_step_command_moves_no_faster_than_the_joints_velocity_limit(hold):
    """A 0.6 rad step (60 rad/s if taken in one 10 ms period) reaches the follower as a ramp at the
    joints' velocity limit, 4.8 rad/s (models/omx_arm.sdf): θ moves at most 0.048 rad per period,
    and the first-order hold's ω, the ramp's slope, never exceeds the limit."""
    target = np.concatenate([HOME + np.array([0.6, 0.3, -0.3, 0.6, 0.6]), np.zeros(2 * NUM_JOINTS)])

    class Step:
        chunk_size, action_dim, cameras = 5, ARM_STATE_SIZE, ()

        def predict(self, state, images):
            return np.tile(target, (5, 1))

    station = _station(Step(), ExecutionConfig(hold=hold), cameras=None)
    context, logs = _run(station, 0.3, "leader_command")
    command = logs["leader_command"]
    limit = 4.8
    per_period = np.abs(np.diff(command[::10, :NUM_JOINTS], axis=0))
    assert per_period.max() <= limit * 0.01 + 1e-12
    assert np.abs(command[:, NUM_JOINTS : 2 * NUM_JOINTS]).max() <= limit + 1e-9
    # It still arrives: 0.6 rad at 0.048 rad per period takes 13 periods.
    np.testing.assert_allclose(command[200, :NUM_JOINTS], target[:NUM_JOINTS], atol=1e-12)
    counts = station.GetSubsystemByName("policy").counts(context)
    assert counts["held_steps"] == 0 and counts["rate_limited_steps"] == 12


@pytest.mark.parametrize("mode", ["chunk", "ensemble"])
def test_a_partly_non_finite_chunk_is_rejected_whole_and_the_step_holds(mode):
    """One NaN row in the second chunk: none of its rows is executed, in either mode."""

    def one_bad_row(chunk, calls):
        if calls == 2:
            chunk[7] = np.nan
            chunk[:, 0] += 0.3  # the finite rows differ from every other chunk's: none may show
        return chunk

    policy = ScriptedPolicy(chunk_size=10, corrupt=one_bad_row)
    station = _station(policy, ExecutionConfig(mode=mode))
    context, logs = _run(station, 0.3, "leader_command")
    counts = station.GetSubsystemByName("policy").counts(context)
    assert counts["rejected_chunks"] == 1 and counts["held_steps"] == 1
    waist = logs["leader_command"][:, 0]
    assert waist.max() < HOME[0] + 0.1  # the bad chunk's +0.3 never reached the command
    # The step of the rejected chunk holds (ω = 0 for that period), and the next step queries again.
    assert counts["queries"] == policy.calls


def test_a_policy_unsafe_for_a_second_is_stopped_and_the_trial_ends_with_the_reason():
    from biact_drake import evaluation as ev

    class Broken(ScriptedPolicy):
        cameras = ()
        training_data = None

    policy = Broken(chunk_size=10, corrupt=_nan)
    setup = ev.EvalSetup(policy="broken", task="pick_place", execution=ExecutionConfig(mode="ensemble"), time_cap=5.0)
    (job,) = ev.plan_trials("pick_place", ["foam_ball"], 1, seed=3)
    result = ev.run_trial(setup, job, policy)
    # Unsafe from step 2 (t = 0.02 s) on: stopped at step 101, the trial ends at the next check (1.5 s).
    assert result.stop_reason is not None and "unsafe" in result.stop_reason and "1.01 s" in result.stop_reason
    assert result.duration_s == pytest.approx(1.5)
    assert result.held_steps == 100 and not any(result.stages.values())
    summary = ev.summarize_trials([result])
    assert summary["stopped_broken"] == [
        {"index": 0, "object": "foam_ball", "seed": job.seed, "reason": result.stop_reason}
    ]
    with pytest.raises(ConfigError, match="unsafe_stop_s"):
        ExecutionConfig(unsafe_stop_s=0.0).validate()


@pytest.mark.parametrize("boundary", ["next", "hold"])
def test_the_chunk_boundary_keeps_the_ramp_going_or_holds_one_period(boundary):
    """Chunks that move the waist on at a steady 0.1 rad/s: with the "next" boundary the command
    never stands still; with "hold" it stands still for the period at each chunk's last entry."""

    class Steady:
        """Chunks along one line in time, waist = home + 0.1 rad/s · t, whatever the follower does."""

        chunk_size, action_dim, cameras, calls = 10, ARM_STATE_SIZE, (), 0

        def predict_at(self, step, state, images):
            self.calls += 1
            chunk = np.tile(np.concatenate([HOME, np.zeros(2 * NUM_JOINTS)]), (self.chunk_size, 1))
            chunk[:, 0] += 0.001 * (step + np.arange(self.chunk_size))
            return chunk

    policy = Steady()
    station = _station(policy, ExecutionConfig(mode="chunk", chunk_boundary=boundary), cameras=None)
    context, logs = _run(station, 0.5, "leader_command")
    omega = logs["leader_command"][5:495:10, NUM_JOINTS]  # mid-period ω of the waist, per period
    if boundary == "next":
        np.testing.assert_allclose(omega, 0.1, rtol=1e-9)
        assert station.GetSubsystemByName("policy").counts(context)["queries"] == 6  # at steps 0, 9, …, 45
    else:
        assert np.sum(omega == 0.0) >= 4  # the last entry of each chunk
        assert station.GetSubsystemByName("policy").counts(context)["queries"] == 5
    with pytest.raises(ConfigError, match="chunk_boundary"):
        ExecutionConfig(chunk_boundary="late").validate()


def test_the_force_channel_acts_on_the_commanded_torque_only_in_bi_act():
    """Perturbing the τ of the command moves a Bi-ACT follower and does nothing without force."""

    def follower_motion(force_channel: bool, tau: float) -> np.ndarray:
        station = _station(None, cameras=None, force_channel=force_channel)
        command = np.concatenate([HOME, np.zeros(NUM_JOINTS), np.full(NUM_JOINTS, tau)])
        builder = DiagramBuilder()
        builder.AddNamedSystem("station", station)
        source = builder.AddSystem(TrajectorySource(PiecewisePolynomial(command.reshape(-1, 1))))
        builder.Connect(source.get_output_port(), station.GetInputPort("leader_command"))
        log = LogVectorOutput(station.GetOutputPort("plant_state"), builder, 0.01)
        simulator = Simulator(builder.Build())
        simulator.AdvanceTo(0.3)
        return log.FindLog(simulator.get_context()).data().T

    without = [follower_motion(False, tau) for tau in (0.0, 0.3)]
    np.testing.assert_array_equal(without[0], without[1])
    with_force = [follower_motion(True, tau) for tau in (0.0, 0.3)]
    assert np.abs(with_force[0] - with_force[1]).max() > 1e-3


def test_a_w_o_force_policy_runs_with_the_force_channel_off():
    station = _station(ScriptedPolicy(action_dim=2 * NUM_JOINTS))
    law = station.GetSubsystemByName("controller").GetSubsystemByName("law")
    gain = law.D()  # rows: follower currents; columns: [follower estimates (20), leader command (15)]
    np.testing.assert_array_equal(gain[:, 20 + 2 * NUM_JOINTS :], 0.0)
    np.testing.assert_array_equal(gain[:, 2 * NUM_JOINTS : 3 * NUM_JOINTS], 0.0)
    bi_act = _station(ScriptedPolicy()).GetSubsystemByName("controller").GetSubsystemByName("law").D()
    assert np.abs(bi_act[:, 20 + 2 * NUM_JOINTS :]).max() > 0


def _nan(chunk, calls):
    if calls >= 3:
        chunk[:] = np.nan
    return chunk


def _runaway(chunk, calls):
    if calls >= 3:
        chunk[:, 1] = 3.0  # the shoulder far beyond its 1.57 rad limit
        chunk[:, 10:] = 40.0  # and a torque no motor has
    return chunk


@pytest.mark.parametrize("mode", ["chunk", "ensemble"])
@pytest.mark.parametrize("corrupt", [_nan, _runaway], ids=["nan", "out_of_range"])
def test_unsafe_predictions_never_reach_the_motors(mode, corrupt, caplog):
    from biact_drake.evaluation.trial import _follower_joints

    station = _station(ScriptedPolicy(chunk_size=10, corrupt=corrupt), ExecutionConfig(mode=mode))
    with caplog.at_level(logging.WARNING, logger="biact_drake.autonomy.system"):
        context, logs = _run(station, 0.6, "plant_state", "current", "leader_command")
    counts = station.GetSubsystemByName("policy").counts(context)
    # From the third query on, every chunk is unsafe.
    assert counts["steps"] == 60
    if mode == "chunk":  # queries at steps 0, 9, 18, … (each at its chunk's last entry): 18-59 held
        assert counts["held_steps"] == 42
    elif corrupt is _runaway:  # queries every step; from step 2 the average is out of range
        assert counts["held_steps"] == 58
    else:  # a non-finite chunk is rejected whole and its step holds
        assert counts["rejected_chunks"] == 58 and counts["held_steps"] == 58
    assert sum("unsafe command" in r.message for r in caplog.records) == 1  # warned once
    command = logs["leader_command"]
    assert np.all(np.isfinite(command)) and np.all(np.abs(command[:, 10:]) < 6)
    assert np.abs(logs["current"]).max() <= StationConfig().nominal.current_limit + 1e-9
    plant = station.GetSubsystemByName("plant")
    follower = _follower_joints(plant)
    lower, upper, _ = follower.motor_limits(plant)
    theta = follower.motor_positions(logs["plant_state"][:, : plant.num_positions()])
    assert np.all(theta >= lower - 0.01) and np.all(theta <= upper + 0.01)
    # θ is held and ω = 0 from the first held step on.
    held = command[250:]
    np.testing.assert_allclose(held[:, NUM_JOINTS : 2 * NUM_JOINTS], 0.0, atol=1e-12)
    np.testing.assert_allclose(held[:, :NUM_JOINTS] - held[-1, :NUM_JOINTS], 0.0, atol=1e-12)


def test_an_exception_in_the_policy_names_the_time_and_the_policy():
    def boom(chunk, calls):
        if calls == 2:
            raise RuntimeError("out of memory")
        return chunk

    with pytest.raises(PolicyError, match=r"ScriptedPolicy raised at t = 0\.090 s.*out of memory"):
        _run(_station(ScriptedPolicy(corrupt=boom)), 0.3)
    with pytest.raises(PolicyError, match=r"shape \(3, 15\)"):
        _run(_station(ScriptedPolicy(corrupt=lambda chunk, calls: chunk[:3])), 0.05)
    # A policy that predicts done: its own shapes are named, not the system's chunk with the done column.
    narrow = DonePolicy(done_from=99, corrupt=lambda chunk, calls: chunk[:, :14])
    narrow.execute_steps = 1
    with pytest.raises(PolicyError, match=r"shape \(10, 14\)"):
        _run(_station(narrow, ExecutionConfig(mode="ensemble"), cameras=None), 0.05)
    short_done = DonePolicy(done_from=99)
    short_done.execute_steps = 1
    short_done.predict_with_done = lambda state, images: (np.zeros((10, 15)), np.zeros(3))
    with pytest.raises(PolicyError, match=r"done probabilities have shape \(3,\)"):
        _run(_station(short_done, ExecutionConfig(mode="ensemble"), cameras=None), 0.05)


def test_a_context_is_reset_and_reused_for_the_next_trial():
    policy = ScriptedPolicy(chunk_size=10)
    station = _station(policy, ExecutionConfig(mode="ensemble"))
    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    initial = simulator.get_context().Clone()
    simulator.AdvanceTo(0.2)
    first = station.GetOutputPort("plant_state").Eval(station.GetMyContextFromRoot(simulator.get_context())).copy()
    simulator.get_mutable_context().SetTimeStateAndParametersFrom(initial)
    simulator.Initialize()
    assert station.GetSubsystemByName("policy").counts(simulator.get_context())["steps"] == 0
    simulator.AdvanceTo(0.2)
    second = station.GetOutputPort("plant_state").Eval(station.GetMyContextFromRoot(simulator.get_context()))
    np.testing.assert_array_equal(first, second)


def test_the_ensembler_peeks_the_next_step_without_consuming_it():
    ensembler = TemporalEnsembler(chunk_size=3, m=0.0)
    ensembler.add(np.array([[1.0], [2.0], [3.0]]))
    assert ensembler.peek(1) == pytest.approx([2.0])
    assert ensembler.step() == pytest.approx([1.0])
    assert ensembler.peek(0) == pytest.approx([2.0])
    assert ensembler.peek(2) is None


def test_ensemble_mode_weighs_the_chunks_at_the_configured_rate():
    # Query n commands the waist to 0.01·n rad over its whole chunk. After query n the first-order
    # hold ramps to the next step's command, the weighted mean of the nine chunks (of ten steps)
    # that cover it so far: 0.01·(n − 4) with every chunk alike (m = 0), ≈ 0.01·(n − 8) when the
    # oldest outweighs the rest (m = 20); the ramps differ by 0.04 rad throughout.
    def waist_by_query(chunk, calls):
        chunk[:, 0] = 0.01 * calls
        return chunk

    waist = {}
    for m in (0.0, 20.0):
        station = _station(ScriptedPolicy(corrupt=waist_by_query), ExecutionConfig(mode="ensemble", ensemble_rate=m))
        _, logs = _run(station, 0.2, "leader_command")
        waist[m] = logs["leader_command"][-50:, 0]
    np.testing.assert_allclose(waist[0.0] - waist[20.0], 0.04, atol=1e-6)


def test_the_ensembling_rate_may_favour_the_newer_chunks_down_to_minus_one():
    ExecutionConfig(mode="ensemble", ensemble_rate=-1.0)
    with pytest.raises(ConfigError, match=r"ensemble_rate must be >= -1"):
        ExecutionConfig(mode="ensemble", ensemble_rate=-1.5)


def test_a_command_just_past_a_joint_limit_is_clamped_to_it_not_held():
    def open_past_the_stop(chunk, calls):
        chunk[:, NUM_JOINTS - 1] = 2.78  # the gripper's stop is 2.75 rad (27.5 mm)
        return chunk

    station = _station(ScriptedPolicy(corrupt=open_past_the_stop), ExecutionConfig(mode="chunk"))
    context, logs = _run(station, 0.6, "leader_command")  # 1.75 rad at the 4.8 rad/s bound: 0.37 s
    assert station.GetSubsystemByName("policy").counts(context)["held_steps"] == 0
    assert logs["leader_command"][:, NUM_JOINTS - 1].max() == pytest.approx(2.75)


def test_the_force_channel_can_follow_the_grip_alone():
    station = _station(ScriptedPolicy(), ExecutionConfig(force_channel="gripper"))
    gain = station.GetSubsystemByName("controller").GetSubsystemByName("law").D()
    tau_command = gain[:, 20 + 2 * NUM_JOINTS :]  # columns of the leader command's τ
    np.testing.assert_array_equal(tau_command[: NUM_JOINTS - 1], 0.0)
    assert abs(tau_command[NUM_JOINTS - 1, NUM_JOINTS - 1]) > 0
