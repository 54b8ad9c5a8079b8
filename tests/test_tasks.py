"""The pick-and-place task: kinematics, the nine objects, the scripted operator, the judges."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from biact_drake.station.config import StationConfig
from biact_drake.station.plant import FOLLOWER, AddStationPlant
from biact_drake.tasks import grip_by_feel
from biact_drake.tasks.demonstration import run_scripted_demonstration
from biact_drake.tasks.kinematics import PAD_CENTRE, arm_ik, gripper_angle_for_gap
from biact_drake.tasks.objects import OBJECTS, PAPER_OBJECTS, TRAINED_OBJECTS
from biact_drake.tasks.pick_place import CIRCLE_XY, DURATION_RANGE, STAND_XY, judge_pick_place


def test_ik_matches_the_models_forward_kinematics():
    config = StationConfig()
    builder = DiagramBuilder()
    plant, _, arms = AddStationPlant(builder, config)
    context = plant.CreateDefaultContext()
    follower = arms[FOLLOWER]
    for point, pitch in [
        ((0.13, -0.1425, 0.05), np.pi / 2),
        ((0.13, 0.1425, 0.10), np.pi / 2),
        ((0.2, 0.05, 0.08), 1.2),
    ]:
        theta = arm_ik(point, pitch)
        q = plant.GetPositions(context)
        follower.set_motor_positions(plant, q, np.append(theta, 1.0))
        plant.SetPositions(context, q)
        X_WG = plant.GetFrameByName("link5", follower.instance).CalcPoseInWorld(context)
        np.testing.assert_allclose(X_WG.multiply([PAD_CENTRE, 0.0, 0.0]), point, atol=1e-9)
        np.testing.assert_allclose(theta[1:].sum(), pitch, atol=1e-12)
    with pytest.raises(ValueError, match="out of the arm's reach"):
        arm_ik((0.5, 0.0, 0.3))


def test_the_nine_objects_are_the_papers():
    # OBJECTS holds the nine and what a task registers (grip_by_feel's balls).
    assert len(PAPER_OBJECTS) == 9 and set(TRAINED_OBJECTS) == {"foam_ball", "softball"}
    assert set(OBJECTS) == {*PAPER_OBJECTS, *grip_by_feel.MEMBERS}
    liquid = {name for name in PAPER_OBJECTS if OBJECTS[name].liquid_fraction > 0}
    assert liquid == {"eye_cream_jar", "glue_jar"}
    softball, table_tennis = OBJECTS["softball"], OBJECTS["table_tennis_ball"]
    assert (softball.diameter, softball.mass) == (0.066, 0.030)
    assert softball.stiffness < OBJECTS["foam_ball"].stiffness < table_tennis.stiffness


@pytest.mark.parametrize("name", [name for name in PAPER_OBJECTS if name not in TRAINED_OBJECTS])
def test_the_scripted_operator_picks_and_places_every_object(name):
    """The seven unseen objects, seed 1 (the two trained ones, seeds 1-3: the tests below)."""
    demo = run_scripted_demonstration("pick_place", name, seed=1)
    assert demo.stages == {"pick": True, "move": True, "place": True}, demo.stages


TRAINED_SEEDS = (1, 2, 3)


@pytest.fixture(scope="module")
def trained_demos():
    return {
        (name, seed): run_scripted_demonstration("pick_place", name, seed=seed)
        for name in TRAINED_OBJECTS
        for seed in TRAINED_SEEDS
    }


def test_trained_object_demonstrations_last_like_the_papers_and_succeed(trained_demos):
    for (name, seed), demo in trained_demos.items():
        assert DURATION_RANGE[0] <= demo.duration <= DURATION_RANGE[1], (name, seed, demo.duration)
        assert all(demo.stages.values()), (name, seed, demo.stages)


def test_the_operator_keeps_the_gripper_open_until_the_arm_is_home(trained_demos):
    """After the release the fingers stay open through the whole swing home, closing only there:
    fingers closing beside the placed object can catch it on the way back."""
    from biact_drake.tasks.pick_place import make_pick_place_plan

    home = np.asarray(StationConfig().initial_positions)
    for (name, seed), demo in trained_demos.items():
        opening = make_pick_place_plan(name, seed, home).grasps[0].gripper_open
        follower = demo.signals["follower_state"]
        released = np.flatnonzero((demo.times > 5.0) & (follower[:, 4] > opening - 0.05))[0]
        swinging = np.abs(follower[released:, 0] - home[0]) > 0.1  # the base still turning home
        assert swinging.sum() > 30, (name, seed)  # the arm leaves the circle after the release
        assert follower[released:, 4][swinging].min() > opening - 0.1, (name, seed)
        assert follower[-1, 4] < opening - 0.3, (name, seed)  # and relaxes once home


def grip_stiffness(demo) -> float:
    """Follower gripper reaction torque per radian squeezed past first contact, while carried.

    The force channel (τ̂ of the gripper) against how far the fingers closed beyond the
    object's width: what a hard and a soft object leave in the recording.
    """
    follower = demo.signals["follower_state"]
    carried = demo.object_positions[:, 2] > demo.object_positions[30, 2] + 0.02
    squeeze = gripper_angle_for_gap(OBJECTS[demo.object_name].diameter) - follower[carried, 4]
    return float(np.abs(follower[carried, 14]).mean() / max(squeeze.mean(), 1e-4))


def test_the_force_channel_differs_between_softball_and_foam_ball(trained_demos):
    soft = np.mean([grip_stiffness(trained_demos[("softball", s)]) for s in TRAINED_SEEDS])
    hard = np.mean([grip_stiffness(trained_demos[("foam_ball", s)]) for s in TRAINED_SEEDS])
    assert hard > 3 * soft, (hard, soft)


def _trajectory(points, steps=50):
    """Piecewise-linear object positions through the given points, 100 Hz."""
    path = np.concatenate([np.linspace(a, b, steps) for a, b in zip(points[:-1], points[1:], strict=True)])
    return np.arange(len(path)) * 0.01, path


def test_judge_accepts_a_placement_and_rejects_drops():
    spec = OBJECTS["foam_ball"]
    on_stand = np.array([*STAND_XY, 0.047])
    lifted = on_stand + [0, 0, 0.06]
    above_circle = np.array([*CIRCLE_XY, 0.1])
    in_circle = np.array([*CIRCLE_XY, spec.rest_height])
    hold = [on_stand] * 2
    times, path = _trajectory([*hold, lifted, above_circle, in_circle, in_circle])
    assert judge_pick_place(spec, times, path).as_dict() == {"pick": True, "move": True, "place": True}
    # Dropped on the way, outside the circle.
    dropped = np.array([0.13, 0.0, spec.rest_height])
    times, path = _trajectory([*hold, lifted, dropped, dropped])
    assert judge_pick_place(spec, times, path).as_dict() == {"pick": True, "move": False, "place": False}
    # Carried over, but released outside the circle.
    outside = np.array([CIRCLE_XY[0] + 0.06, CIRCLE_XY[1], spec.rest_height])
    times, path = _trajectory([*hold, lifted, above_circle, outside, outside])
    assert judge_pick_place(spec, times, path).as_dict() == {"pick": True, "move": True, "place": False}
    # Never lifted.
    times, path = _trajectory([*hold, on_stand])
    assert judge_pick_place(spec, times, path).as_dict() == {"pick": False, "move": False, "place": False}


# ---------------------------------------------------------------------------------------------
# Put-in-drawer


@pytest.mark.slow
def test_the_scripted_operator_completes_all_five_drawer_stages():
    from biact_drake.data.demonstrations import run_demonstration
    from biact_drake.tasks.drawer import DURATION_RANGE as DRAWER_DURATIONS

    demo = run_demonstration("drawer", "foam_ball", seed=1)
    assert demo.stages == {"open": True, "pick": True, "move": True, "place": True, "close": True}, demo.stages
    assert DRAWER_DURATIONS[0] <= demo.duration <= DRAWER_DURATIONS[1], demo.duration


@pytest.mark.slow
def test_an_over_opened_drawer_derails_and_cannot_be_closed():
    from biact_drake.data.demonstrations import run_demonstration
    from biact_drake.tasks.drawer import DERAIL_OPENING, make_drawer_plan

    plan = make_drawer_plan("foam_ball", 1, StationConfig().initial_positions, opening=0.115)
    demo = run_demonstration("drawer", "foam_ball", seed=1, plan=plan)
    assert not demo.stages["open"] and not demo.stages["close"], demo.stages
    openings = demo.signals["plant_state"][:, _slide_index()]
    assert openings.max() > DERAIL_OPENING
    assert openings[-1] > 0.05  # pushed on, it stays out


def _slide_index() -> int:
    from biact_drake.tasks.drawer import drawer_scene

    builder = DiagramBuilder()
    plant, _, _ = AddStationPlant(builder, StationConfig(), drawer_scene("foam_ball"))
    return plant.GetJointByName("slide").position_start()


def test_the_full_grasp_opening_changes_only_the_gripper_opening():
    """Same seed, same object pose, timing and arm path; the gripper opens all the way for every object."""
    from biact_drake.tasks import get_task
    from biact_drake.tasks.kinematics import GRIPPER_MAX

    home = np.asarray(StationConfig().initial_positions)
    for task, name in (("pick_place", "foam_ball"), ("pick_place", "honey_bottle"), ("drawer", "foam_ball")):
        make_plan = get_task(task).make_plan
        fitted, full = (make_plan(name, 5, home, grasp_opening=opening) for opening in ("fitted", "full"))
        assert full.object_pose.IsExactlyEqualTo(fitted.object_pose)
        np.testing.assert_array_equal(full.arm.times, fitted.arm.times)
        np.testing.assert_array_equal(full.arm.positions[:, :4], fitted.arm.positions[:, :4])
        object_grasp = -1 if task == "pick_place" else 1
        assert fitted.grasps[object_grasp].gripper_open < GRIPPER_MAX - 0.5
        assert full.grasps[object_grasp].gripper_open == GRIPPER_MAX
        assert full.grasps[0].grip_torque == fitted.grasps[0].grip_torque
    with pytest.raises(ValueError, match="unknown grasp opening 'wide'; choose one of fitted, full"):
        get_task("pick_place").make_plan("softball", 0, home, grasp_opening="wide")


@pytest.mark.slow
def test_demonstrations_with_the_full_opening_succeed_within_the_papers_durations():
    from biact_drake.data.demonstrations import run_demonstration

    for name in TRAINED_OBJECTS:
        demo = run_demonstration("pick_place", name, seed=3, grasp_opening="full")
        assert demo.stages == {"pick": True, "move": True, "place": True}, (name, demo.stages)
        assert DURATION_RANGE[0] <= demo.duration <= DURATION_RANGE[1]
