"""grip_by_feel: five balls that look the same, a demonstrator that grips by feel, and a grip of
one angle that cannot suit them all."""

import dataclasses as dc

import numpy as np
import pytest

from biact_drake.core.errors import UserError
from biact_drake.data.demonstrations import run_demonstration
from biact_drake.station.config import CameraConfig, StationConfig
from biact_drake.tasks import get_task, grip_by_feel
from biact_drake.tasks.demonstration import run_scripted_demonstration
from biact_drake.tasks.objects import OBJECTS, PAPER_OBJECTS

HOME = np.asarray(StationConfig().initial_positions, dtype=float)


def test_the_members_look_the_same_and_differ_only_in_their_core():
    from biact_drake.tasks.objects import _COLORS, object_sdf

    specs = [OBJECTS[name] for name in grip_by_feel.MEMBERS]
    assert len({spec.stiffness for spec in specs}) == 5
    assert {dc.replace(spec, name="", hardness="medium") for spec in specs} == {
        dc.replace(specs[0], name="", hardness="medium")
    }
    assert len({_COLORS[name] for name in grip_by_feel.MEMBERS}) == 1
    # What the cameras render (the visual geometry and its colour) is the same text for all five.
    visuals = {object_sdf(spec).split("<visual")[1].split("</visual>")[0] for spec in specs}
    assert len(visuals) == 1
    assert not set(grip_by_feel.MEMBERS) & set(PAPER_OBJECTS)


def test_the_task_takes_its_members_and_refuses_other_objects():
    task = get_task("grip_by_feel")
    assert task.objects_to_evaluate() == list(grip_by_feel.MEMBERS)
    assert task.objects_to_evaluate("all") == list(grip_by_feel.MEMBERS)
    assert task.default_objects == grip_by_feel.TRAINED_MEMBERS
    with pytest.raises(UserError, match="grip_by_feel's objects"):
        task.objects_to_evaluate("softball")
    with pytest.raises(ValueError, match="grip_by_feel's objects"):
        task.make_plan("softball", 0, HOME)
    # The paper's task still means its nine by "all".
    assert get_task("pick_place").objects_to_evaluate("all") == list(PAPER_OBJECTS)


def test_the_crush_judge_reads_a_sustained_squeeze_not_a_touch():
    spec = OBJECTS["ball_rigid"]
    times = np.arange(300) * 0.01
    positions = np.tile([0.13, -0.14, 0.06], (300, 1))
    limit_torque = grip_by_feel.CRUSH_FORCE * 2 * 0.01  # the contact torque at the crush limit

    def judge(torques):
        return grip_by_feel.judge_grip_by_feel(spec, times, positions, torques).as_dict()

    spike = np.full(300, 0.5 * limit_torque)
    spike[100:104] = 3 * limit_torque  # 40 ms: shorter than CRUSH_HOLD
    assert judge(spike)["intact"]
    held = spike.copy()
    held[100:106] = 1.1 * limit_torque  # 60 ms above the limit
    assert judge(held) == {"pick": False, "move": False, "place": False, "intact": False}
    # The squeeze is the motor-side contact torque through both fingers' lever.
    assert grip_by_feel.squeeze_forces([limit_torque])[0] == pytest.approx(grip_by_feel.CRUSH_FORCE)


def test_the_judge_needs_the_contact_torques():
    task = get_task("grip_by_feel")
    with pytest.raises(ValueError, match="contact torques"):
        task.judge("ball_rigid", np.arange(3) * 0.01, np.zeros((3, 3)))


def _peak_squeeze(demo) -> float:
    return grip_by_feel.peak_squeeze(demo.times, demo.signals["follower_contact_torque"][:, -1])


@pytest.mark.parametrize("name", ["ball_very_soft", "ball_rigid"])
def test_the_demonstrator_grips_the_softest_and_the_stiffest_by_feel(name):
    demo = run_scripted_demonstration("grip_by_feel", name, 3)
    assert all(demo.stages.values()), demo.stages
    assert 3.0 < _peak_squeeze(demo) < grip_by_feel.CRUSH_FORCE


@pytest.fixture(scope="module")
def cracked_rigid_ball():
    """The baseline's deep grip on the rigid ball, recorded (tiny cameras: the oracle needs none)."""
    return run_demonstration(
        "grip_by_feel",
        "ball_rigid",
        3,
        plan=grip_by_feel.make_fixed_angle_plan("ball_rigid", 3, HOME, 0.006),
        record=True,
        cameras=CameraConfig(height=32, width=48),
    )


def test_one_gripper_angle_drops_the_soft_ball_or_cracks_the_rigid_one(cracked_rigid_ball):
    """The baseline closes every ball to one angle: shallow, the soft ball slides out of the pads;
    deep enough to hold it, the same angle cracks the rigid ball (the docs' table has every depth)."""
    soft = run_scripted_demonstration(
        "grip_by_feel", "ball_very_soft", 3, plan=grip_by_feel.make_fixed_angle_plan("ball_very_soft", 3, HOME, 0.002)
    )
    assert soft.stages["intact"] and not soft.stages["place"], soft.stages
    rigid = cracked_rigid_ball
    assert not rigid.stages["intact"] and _peak_squeeze(rigid) > grip_by_feel.CRUSH_FORCE


def test_a_trial_logs_the_squeeze_for_its_judge(cracked_rigid_ball, tmp_path):
    """The oracle redoes the cracking grip in a trial: the trial logs the follower's contact torque
    for the judge (which needs it: test_the_judge_needs_the_contact_torques), and the judge fails
    ``intact``, and so every stage, as it did in the demonstration."""
    from biact_drake import evaluation as ev
    from biact_drake.data.episodes import write_episode

    write_episode(tmp_path / "episode_000_ball_rigid.hdf5", cracked_rigid_ball.episode)
    setup = ev.EvalSetup(policy=f"replay:{tmp_path}", task="grip_by_feel")
    (result,) = ev.run_trials(setup, ev.plan_replay(tmp_path, "grip_by_feel"))
    assert result.stages == {"pick": False, "move": False, "place": False, "intact": False}


def test_the_hold_is_the_grip_between_the_closing_and_the_release():
    from biact_drake.evaluation.grips import hold_window

    command = np.array([1.0] * 3 + [2.75] * 4 + [2.5, 2.2, 1.9, 1.73] + [1.72] * 6 + [2.4, 2.75, 2.75, 1.0])
    np.testing.assert_array_equal(hold_window(command), np.arange(10, 17))  # 1.73 is within the band
    with pytest.raises(ValueError, match="never rises"):
        hold_window(command[:17])


def test_the_grip_probe_compares_the_plans_with_and_without_the_felt_torque(
    tiny_checkpoint, pick_place_collection, tmp_path
):
    """Along a recorded demonstration: the hold is the demonstrator's, the plans are the policy's
    own open-loop chunks with τ̂ as recorded and zeroed, and the file renders as its table."""
    import json

    from biact_drake.core.config import NUM_JOINTS
    from biact_drake.data.episodes import read_episode
    from biact_drake.evaluation.grips import PROBE_EVERY_S, grip_probe_table, hold_window, write_grip_probe
    from biact_drake.policy.inference import ActPolicy

    _, jobs, _ = pick_place_collection
    path = write_grip_probe(tmp_path / "probe.json", str(tiny_checkpoint), [jobs[0].path], note="test")
    (ball,) = json.loads(path.read_text())["balls"]
    episode = read_episode(jobs[0].path)
    rate, every = episode.record_rate_hz, round(PROBE_EVERY_S * episode.record_rate_hz)
    indices = np.arange(0, len(episode), every)
    hold = indices[hold_window(episode.action[indices, 4])]
    assert ball["hold_s"] == [hold[0] / rate, hold[-1] / rate] and ball["object"] == jobs[0].object_name
    assert ball["demonstrator_hold_rad"] == pytest.approx(episode.action[hold, 4].mean())
    policy = ActPolicy.load(tiny_checkpoint)
    frames = {camera: episode.images[camera][hold[0]] for camera in policy.cameras}
    blind = episode.follower[hold[0]].copy()
    blind[2 * NUM_JOINTS :] = 0.0
    assert ball["plan_lowest_at_contact_rad"] == pytest.approx(
        policy.predict(episode.follower[hold[0]], frames)[:, 4].min()
    )
    assert ball["plan_lowest_at_contact_without_tau_rad"] == pytest.approx(policy.predict(blind, frames)[:, 4].min())
    assert ball["max_tau_effect_rad"] > 0  # a Bi-ACT policy reads τ̂
    table = grip_probe_table(json.loads(path.read_text()))
    assert f"| {jobs[0].object_name} | {ball['demonstrator_hold_rad']:.2f} |" in table


def _gripper_commands(plan, seconds: float) -> tuple[np.ndarray, np.ndarray, float | None]:
    """The scripted operator's gripper command every 10 ms for ``seconds``, feeling nothing, and
    when it finished its plan (None: not by then)."""
    from pydrake.systems.analysis import Simulator

    from biact_drake.core.config import NUM_JOINTS
    from biact_drake.tasks.grasping import ScriptedGraspOperator

    operator = ScriptedGraspOperator(plan)
    simulator = Simulator(operator)
    context = simulator.get_mutable_context()
    operator.hand_torque_input.FixValue(context, np.zeros(NUM_JOINTS))
    times, commands, finished = [], [], None
    for t in np.arange(0.0, seconds, 0.01):
        simulator.AdvanceTo(t)
        times.append(t)
        commands.append(operator.GetOutputPort("hand_target").Eval(context)[NUM_JOINTS - 1])
        if finished is None and operator.finished(context):
            finished = t
    return np.array(times), np.array(commands), finished


def test_a_gentle_touch_slows_the_closing_over_the_balls_surface_only():
    """With a touch rate the demonstrator closes at it from just outside the ball's surface to
    just inside, then speeds up again; above the span, the closing is the plan's without a touch."""
    from biact_drake.tasks.grasping import TOUCH_RAMP
    from biact_drake.tasks.kinematics import gripper_angle_for_gap

    plain = grip_by_feel.make_grip_by_feel_plan("ball_soft", 3, HOME, grasp_opening="full")
    gentle = grip_by_feel.make_grip_by_feel_plan("ball_soft", 3, HOME, grasp_opening="full", touch_rate=0.1)
    (grasp,) = gentle.grasps
    outside, inside = grip_by_feel.TOUCH_GAPS
    assert grasp.touch_from == pytest.approx(gripper_angle_for_gap(grip_by_feel.DIAMETER + outside))
    assert grasp.touch_to == pytest.approx(gripper_angle_for_gap(grip_by_feel.DIAMETER - inside))
    # Everything but the touch is the plain plan's: the same seed's poses, timing and grip.
    assert dc.replace(grasp, touch_rate=0.0, touch_from=0.0, touch_to=0.0) == plain.grasps[0]
    end = gentle.duration + 6.0
    times, commands, finished = _gripper_commands(gentle, end)
    _, plain_commands, plain_finished = _gripper_commands(plain, end)
    rate = -np.gradient(commands, times)
    closing = (times > grasp.close_start + 0.5) & (times < times[np.argmin(commands)])  # eased in, not yet shut
    above = closing & (commands > grasp.touch_from + 0.02)
    within = closing & (commands < grasp.touch_from - 0.01) & (commands > grasp.touch_to + 0.01)
    beyond = closing & (commands < grasp.touch_to - TOUCH_RAMP - 0.02) & (commands > 0.05)
    assert above.any() and within.any() and beyond.any()
    np.testing.assert_allclose(rate[above], grip_by_feel.CLOSE_RATE, rtol=0.02)
    np.testing.assert_allclose(rate[within], 0.1, rtol=0.02)
    np.testing.assert_allclose(rate[beyond], grip_by_feel.CLOSE_RATE, rtol=0.02)
    # Past the span it speeds up gradually (a sudden speed-up is felt as a grip), never at once.
    ramp = closing & (commands < grasp.touch_to - 0.01) & (commands > grasp.touch_to - TOUCH_RAMP + 0.01)
    assert ramp.sum() > 10 and np.all(np.diff(rate[ramp]) > 0)
    assert 0.1 < rate[ramp].min() < rate[ramp].max() < grip_by_feel.CLOSE_RATE
    assert np.diff(rate[closing & (commands > 0.05)]).max() < 0.05  # no sudden speed-up anywhere
    np.testing.assert_allclose(
        commands[times < grasp.close_start + 1.0], plain_commands[times < grasp.close_start + 1.0]
    )
    # Nothing felt, it waits longer for a grip than the plain operator: the touch's own time.
    assert grasp.touch_seconds == pytest.approx((grasp.touch_from - grasp.touch_to + TOUCH_RAMP) / 0.1)
    assert finished - plain_finished == pytest.approx(grasp.touch_seconds, abs=0.02)


def test_a_touch_rate_is_the_grip_by_feel_demonstrators_and_slower_than_its_closing(tmp_path):
    from biact_drake.data.collect import job_attributes, plan_collection
    from biact_drake.data.config import RecorderConfig
    from biact_drake.evaluation.reproduce import ReproducePlan, plan_stages

    with pytest.raises(ValueError, match="no gentle touch"):
        plan_collection("pick_place", ["softball"], 1, tmp_path, touch_rate=0.1)
    for bad in (-0.1, 0.01, grip_by_feel.CLOSE_RATE, float("nan")):
        with pytest.raises(ValueError, match="touch rate must be in"):
            plan_collection("grip_by_feel", ["ball_rigid"], 1, tmp_path, touch_rate=bad)
    with pytest.raises(UserError, match="touch rate must be in"):
        ReproducePlan(out=tmp_path, tasks=("grip_by_feel",), touch_rate=1.0)
    with pytest.raises(ValueError, match="touch rate must be in"):  # a demonstration checks it too
        run_scripted_demonstration("grip_by_feel", "ball_rigid", 0, touch_rate=-0.1)
    (job,) = plan_collection("grip_by_feel", ["ball_rigid"], 1, tmp_path, touch_rate=0.1)
    assert job.touch_rate == 0.1
    # A kept file must have been recorded with it (test_collect: and a file without it, without).
    assert job_attributes(job, StationConfig(), CameraConfig(), RecorderConfig())["touch_rate"] == 0.1
    # reproduce collects with it, grip_by_feel only.
    plan = ReproducePlan(out=tmp_path, tasks=("grip_by_feel", "pick_place"), episodes=1, touch_rate=0.1)
    commands = {stage.name: stage.command for stage in plan_stages(plan) if stage.kind == "collect"}
    grip = commands["collect grip_by_feel"]
    assert grip[grip.index("--touch-rate") + 1] == "0.1"
    odd = ReproducePlan(out=tmp_path, tasks=("grip_by_feel",), episodes=1, touch_rate=0.1234567)
    (stage,) = [stage for stage in plan_stages(odd) if stage.kind == "collect"]
    assert float(stage.command[stage.command.index("--touch-rate") + 1]) == 0.1234567  # not rounded
    assert "--touch-rate" not in commands["collect pick_place"]


@pytest.mark.slow
def test_the_gently_touching_demonstrator_grips_the_softest_ball_and_records_its_touch():
    """The very soft ball is the one the touch slows most: the grip is felt past the touch's
    speed-up, and a felt speed-up would have stopped the closing short of holding it."""
    demo = run_demonstration(
        "grip_by_feel", "ball_very_soft", 3, record=True, cameras=CameraConfig(height=32, width=48), touch_rate=0.1
    )
    assert all(demo.stages.values()), demo.stages
    assert 3.0 < _peak_squeeze(demo) < grip_by_feel.CRUSH_FORCE
    assert demo.episode.attrs["touch_rate"] == 0.1
