"""Robustness sweeps: each factor changes the simulation, and only what it names; a sweep writes its outputs."""

from __future__ import annotations

import dataclasses as dc
import json
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from biact_drake import cli
from biact_drake.autonomy.station import MakeAutonomousStation
from biact_drake.core.config import NUM_JOINTS
from biact_drake.evaluation.setup import EvalSetup
from biact_drake.evaluation.sweep import apply_factor, parse_vary
from biact_drake.station.cameras import rgb_array
from biact_drake.station.config import CameraConfig, PerturbationConfig, StationConfig
from biact_drake.station.plant import AddStationPlant
from biact_drake.tasks import get_task

CAMERAS = CameraConfig(height=48, width=64)


def _run(config=None, perturbation=None, command_step_at=None, seconds=0.3, cameras=CAMERAS):
    """The follower under a held leader command (a 0.2 rad shoulder step at ``command_step_at``)."""
    config = config or StationConfig()
    task = get_task("pick_place")
    station = MakeAutonomousStation(
        config,
        scene=task.make_scene("foam_ball", task.object_pose("foam_ball", 3, config.initial_positions)),
        cameras=cameras,
        perturbation=perturbation,
    )
    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station)
    home = np.concatenate([config.initial_positions, np.zeros(2 * NUM_JOINTS)])
    step = home.copy()
    step[1] += 0.2
    at = command_step_at if command_step_at is not None else 10.0
    source = builder.AddSystem(
        TrajectorySource(PiecewisePolynomial.ZeroOrderHold([0.0, at, 20.0], np.column_stack([home, step, step])))
    )
    builder.Connect(source.get_output_port(), station.GetInputPort("leader_command"))
    logs = {name: LogVectorOutput(station.GetOutputPort(name), builder, 0.001) for name in ("plant_state", "current")}
    simulator = Simulator(builder.Build())
    context = station.GetMyContextFromRoot(simulator.get_context())
    image = rgb_array(station.GetOutputPort("overhead_image").Eval(context)) if cameras else None
    simulator.AdvanceTo(seconds)
    data = {name: log.FindLog(simulator.get_context()).data().T for name, log in logs.items()}
    return station, image, data


def test_lighting_changes_the_images_and_nothing_else():
    _, dim, dim_run = _run(perturbation=PerturbationConfig(light_scale=0.5))
    _, bright, bright_run = _run(perturbation=PerturbationConfig(light_scale=1.5))
    assert bright.mean() > 1.3 * dim.mean()
    for name in dim_run:
        np.testing.assert_array_equal(dim_run[name], bright_run[name])
    turned = apply_factor(EvalSetup(policy="x", task="pick_place"), "light_azimuth", 90.0).perturbation
    np.testing.assert_allclose(turned.light_direction, [-0.3, 0.2, -1.0], atol=1e-12)


def test_a_camera_offset_moves_the_picture_only():
    _, still, still_run = _run()
    _, moved, moved_run = _run(perturbation=PerturbationConfig(camera_offset=[0.0, 0.0, 0.03]))
    assert np.abs(moved - still).mean() > 5
    np.testing.assert_array_equal(still_run["plant_state"], moved_run["plant_state"])


def test_an_object_color_paints_the_object_in_the_images_only():
    _, own, own_run = _run(seconds=0.01)
    _, blue, blue_run = _run(perturbation=PerturbationConfig(object_color=[0.0, 0.0, 1.0]), seconds=0.01)
    changed = np.abs(blue.astype(int) - own.astype(int)).sum(-1) > 30  # the foam ball's pixels, (H, W)
    assert 0 < changed.mean() < 0.05  # the ball, not the scene
    blueness = blue[changed][:, 2].astype(int) - blue[changed][:, 0]  # B − R: the yellow ball painted blue
    assert np.median(blueness) > 50 and np.median(own[changed][:, 2].astype(int) - own[changed][:, 0]) < -50
    np.testing.assert_array_equal(own_run["plant_state"], blue_run["plant_state"])
    with pytest.raises(ValueError, match="object_color"):
        PerturbationConfig(object_color=[0.5, 1.5, 0.0]).validate()
    with pytest.raises(ValueError, match="3 values"):
        PerturbationConfig(object_color=[0.5, 0.5]).validate()


def test_the_delay_postpones_the_command_by_exactly_its_length():
    def first_response(delay_ms):
        config = StationConfig()
        config.controller = dc.replace(config.controller, communication_delay=delay_ms / 1000)
        _, _, run = _run(config, command_step_at=0.1, seconds=0.2, cameras=None)
        current = run["current"][:, 1]
        moved = np.nonzero(np.abs(current - current[99]) > 1e-3)[0]
        return moved[0], run

    base, base_run = first_response(0)
    for delay in (1, 5, 10, 20):
        index, run = first_response(delay)
        assert index - base == delay
        # Until the command arrives, nothing differs.
        np.testing.assert_array_equal(run["plant_state"][:base], base_run["plant_state"][:base])


def test_torque_noise_reaches_the_policys_tau_only():
    """The policy reads τ̂ with the named noise (std, fresh each query); θ and ω are untouched."""

    class Recording:
        chunk_size, action_dim, cameras = 1, 3 * NUM_JOINTS, ()

        def __init__(self):
            self.states = []

        def predict(self, state, images):
            self.states.append(np.array(state))
            return np.concatenate([home, np.zeros(2 * NUM_JOINTS)])[None]

    home = np.asarray(StationConfig().initial_positions)
    seen = {}
    for noise in (0.0, 0.05):
        policy = Recording()
        task = get_task("pick_place")
        station = MakeAutonomousStation(
            StationConfig(),
            policy=policy,
            scene=task.make_scene("foam_ball", task.object_pose("foam_ball", 3, home)),
            cameras=None,
            perturbation=PerturbationConfig(torque_noise=noise, noise_seed=4),
        )
        Simulator(station).AdvanceTo(0.3)
        seen[noise] = np.array(policy.states)
    quiet, noisy = seen[0.0], seen[0.05]
    assert len(quiet) == len(noisy) >= 30
    np.testing.assert_array_equal(quiet[:, : 2 * NUM_JOINTS], noisy[:, : 2 * NUM_JOINTS])
    difference = noisy[:, 2 * NUM_JOINTS :] - quiet[:, 2 * NUM_JOINTS :]
    assert 0.035 < difference.std() < 0.065
    assert np.abs(np.diff(difference, axis=0)).min() > 0  # a fresh sample at every query


def test_the_object_offset_and_mass_change_the_object_only(pick_place_collection, tmp_path):
    """Read back from each trial's own plant at its start: the object is where the offset puts it
    and three times as heavy; every other position and every other body's mass is the same."""
    from biact_drake.evaluation.planning import plan_replay
    from biact_drake.evaluation.trial import run_trial

    directory, _, _ = pick_place_collection
    (job,) = [j for j in plan_replay(directory) if j.object_name == "foam_ball"]
    base = EvalSetup(policy=f"replay:{directory}", task="pick_place", time_cap=0.5)
    offset = [0.001, -0.002]
    heavy = dc.replace(base, perturbation=PerturbationConfig(object_mass_scale=3.0, object_offset=offset))
    plain, moved = run_trial(base, job), run_trial(heavy, job)
    assert moved.object_mass_kg == pytest.approx(3.0 * plain.object_mass_kg) and plain.object_mass_kg > 0
    assert moved.other_mass_kg == plain.other_mass_kg
    # Where the object's free joint sits in q (its quaternion, then x, y, z).
    from pydrake.systems.framework import DiagramBuilder

    task = get_task("pick_place")
    plant, _, _ = AddStationPlant(DiagramBuilder(), StationConfig(), task.make_scene("foam_ball", None), ("follower",))
    start = plant.GetJointByName("foam_ball_free").position_start()
    xy = [start + 4, start + 5]
    difference = np.array(moved.start_positions) - np.array(plain.start_positions)
    np.testing.assert_allclose(difference[xy], offset, atol=1e-12)
    np.testing.assert_array_equal(np.delete(difference, xy), 0.0)


def _scene_run(perturbation, seconds=2.0, object_name="softball", seed=11):
    """The trial's scene under a perturbation, the follower held at its start: plant states at 100 Hz."""
    from biact_drake.evaluation.planning import TrialJob
    from biact_drake.evaluation.trial import trial_scene

    config = StationConfig()
    task = get_task("pick_place")
    job = TrialJob(0, "pick_place", object_name, seed)
    pose = task.object_pose(object_name, seed, config.initial_positions)
    scene, forces = trial_scene(task, job, pose, perturbation)
    builder = DiagramBuilder()
    station = builder.AddNamedSystem(
        "station", MakeAutonomousStation(config, scene=scene, scene_forces=forces, perturbation=perturbation)
    )
    home = np.concatenate([config.initial_positions, np.zeros(2 * NUM_JOINTS)])
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial(home.reshape(-1, 1))))
    builder.Connect(source.get_output_port(), station.GetInputPort("leader_command"))
    log = LogVectorOutput(station.GetOutputPort("plant_state"), builder, 0.01)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(seconds)
    return station.GetSubsystemByName("plant"), log.FindLog(simulator.get_context()).data().T


def _body_xyz(plant, states, model):
    joint = plant.GetJointByName(f"{model}_free")
    return states[:, joint.position_start() + 4 : joint.position_start() + 7]


def test_a_nudge_moves_the_stand_and_the_object_on_it_and_nothing_else():
    from biact_drake.tasks.disturbances import NUDGE_SECONDS, STAND_JOINT, nudge_path
    from biact_drake.tasks.pick_place import STAND_XY

    plant0, plain = _scene_run(PerturbationConfig())
    plant, nudged = _scene_run(PerturbationConfig(nudge_mm=30.0))
    assert not plant0.HasJointNamed(STAND_JOINT)  # 0 mm: the scene as it always was
    _, start, direction = nudge_path(0.03, 11, STAND_XY)
    stand = plant.GetJointByName(STAND_JOINT).position_start()
    before, after = int(start * 100) - 1, int((start + NUDGE_SECONDS) * 100) + 20
    moved = nudged[after, stand : stand + 2] - nudged[before, stand : stand + 2]
    np.testing.assert_allclose(moved, 0.03 * direction, atol=5e-4)  # the stand went where the path says
    ball = _body_xyz(plant, nudged, "softball")
    np.testing.assert_allclose(ball[after, :2] - ball[before, :2], 0.03 * direction, atol=3e-3)  # and the ball on it
    assert abs(ball[after, 2] - ball[before, 2]) < 2e-3  # still resting on the pins
    # The follower, which touches neither, moved exactly as without the nudge.
    arm = plant.GetJointByName("joint1", plant.GetModelInstanceByName("follower")).position_start()
    arm0 = plant0.GetJointByName("joint1", plant0.GetModelInstanceByName("follower")).position_start()
    np.testing.assert_allclose(nudged[:, arm : arm + 5], plain[:, arm0 : arm0 + 5], atol=1e-9)


def test_an_object_offset_moves_the_stand_with_it_and_the_object_stays_at_rest():
    """3 cm off: the object starts on its moved stand, resting on the pins as without the offset
    (set beside the pins at their rest height, it would lie in them and be thrown off)."""
    plant0, plain = _scene_run(PerturbationConfig(), seconds=1.0)
    plant, moved = _scene_run(PerturbationConfig(object_offset=[0.03, -0.01]), seconds=1.0)
    ball0, ball = _body_xyz(plant0, plain, "softball"), _body_xyz(plant, moved, "softball")
    np.testing.assert_allclose(ball[-1, :2] - ball0[-1, :2], [0.03, -0.01], atol=1e-4)
    np.testing.assert_allclose(ball[:, 2], ball0[:, 2], atol=1e-4)  # the same rest, throughout


def test_distractors_lie_on_the_table_away_from_the_stand_and_change_nothing_else():
    from biact_drake.tasks.disturbances import DISTRACTOR_SPACING, distractor_placements
    from biact_drake.tasks.objects import OBJECTS
    from biact_drake.tasks.pick_place import STAND_XY

    plant0, plain = _scene_run(PerturbationConfig(), seconds=1.0)
    plant, busy = _scene_run(PerturbationConfig(distractors=2), seconds=1.0)
    placements = distractor_placements("softball", 2, 11)
    assert len({name for name, _ in placements} | {"softball"}) == 3
    centres = []
    for name, pose in placements:
        xyz = _body_xyz(plant, busy, name)[-1]
        assert abs(xyz[2] - OBJECTS[name].rest_height) < 3e-3, name  # at rest on the table
        np.testing.assert_allclose(xyz[:2], pose.translation()[:2], atol=5e-3)
        assert np.linalg.norm(xyz[:2] - STAND_XY) > 0.08
        centres.append(xyz[:2])
    assert np.linalg.norm(centres[0] - centres[1]) >= DISTRACTOR_SPACING - 0.01
    # The trial's own object and the follower start and move as without them.
    np.testing.assert_allclose(_body_xyz(plant, busy, "softball"), _body_xyz(plant0, plain, "softball"), atol=1e-7)
    assert parse_vary("distractors=0,1,2") == ("distractors", [0.0, 1.0, 2.0])
    assert apply_factor(EvalSetup(policy="x", task="pick_place"), "nudge", 20).perturbation.nudge_mm == 20


def test_every_distractor_count_the_config_takes_finds_room_and_a_sweep_refuses_more_before_a_trial(tmp_path, capsys):
    """Places drawn one after another can jam the narrow strip (drawing again then), so the most
    the config takes, MAX_DISTRACTORS, is placed on every seed, each at least the spacing from the
    others and inside the area; one more is refused by the config and by a sweep before it runs any
    value (the count once crashed trials mid-sweep)."""
    from biact_drake.station.config import MAX_DISTRACTORS
    from biact_drake.tasks.disturbances import DISTRACTOR_AREA, DISTRACTOR_SPACING, distractor_placements

    (x0, x1), (y0, y1) = DISTRACTOR_AREA
    for seed in range(1000200000, 1000200060):
        placements = distractor_placements("glue_jar", MAX_DISTRACTORS, seed)
        assert len({name for name, _ in placements} - {"glue_jar"}) == MAX_DISTRACTORS
        xy = np.array([pose.translation()[:2] for _, pose in placements])
        assert np.all((xy >= [x0, y0]) & (xy <= [x1, y1]))
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(MAX_DISTRACTORS, 1)]
        assert gaps.min() >= DISTRACTOR_SPACING
    with pytest.raises(Exception, match=f"0..{MAX_DISTRACTORS}"):
        PerturbationConfig(distractors=MAX_DISTRACTORS + 1).validate()
    from biact_drake.evaluation import shipped_policy

    args = ["sweep", "--policy", str(shipped_policy("pick_place", "bi_act")), "--task", "pick_place"]
    args += ["--objects", "foam_ball", "--trials", "1", "--workers", "1"]
    assert cli.main([*args, "--vary", f"distractors=1,{MAX_DISTRACTORS + 1}", "--out", str(tmp_path / "s")]) == 2
    assert f"0..{MAX_DISTRACTORS}" in capsys.readouterr().err
    assert not (tmp_path / "s" / "distractors_1").exists()  # no value ran


def test_a_recorded_nudged_trial_among_distractors_replays_in_its_own_scene(tiny_checkpoint, tmp_path):
    """A recorded trial keeps its nudge and distractors, and replay rebuilds the plant they made
    (the sliding stand, the other objects): it poses every recorded sample, and the distractors
    lie where the trial put them."""
    from pydrake.geometry import Meshcat

    from biact_drake.data.episodes import read_episode
    from biact_drake.data.replay import NotReplayableError, replay_in_meshcat, scene_for_episode
    from biact_drake.evaluation.planning import TrialJob
    from biact_drake.evaluation.trial import run_trial
    from biact_drake.tasks.disturbances import STAND_JOINT, distractor_placements

    perturbation = PerturbationConfig(nudge_mm=30.0, distractors=2)
    setup = EvalSetup(
        policy=str(tiny_checkpoint), task="pick_place", perturbation=perturbation, time_cap=0.3, record_dir=tmp_path
    )
    result = run_trial(setup, TrialJob(0, "pick_place", "softball", 11))
    episode = read_episode(result.episode, images=False)
    assert (episode.attrs["nudge_mm"], episode.attrs["distractors"]) == (30.0, 2)
    meshcat = Meshcat()
    replay_in_meshcat(episode, meshcat)
    plant, _, _ = AddStationPlant(DiagramBuilder(), StationConfig(), scene_for_episode(episode.attrs), ("follower",))
    for name, pose in distractor_placements("softball", 2, 11):
        assert meshcat.HasPath(f"/drake/replay/{name}"), name
        start = plant.GetJointByName(f"{name}_free").position_start()
        np.testing.assert_allclose(episode.plant_positions[0, start + 4 : start + 6], pose.translation()[:2], atol=5e-3)
    # Without its perturbations the scene is another plant: replay says so rather than mis-posing it.
    bare = {**episode.attrs, "nudge_mm": 0.0, "distractors": 0}
    with pytest.raises(NotReplayableError, match="plant positions"):
        replay_in_meshcat(dc.replace(episode, attrs=bare), Meshcat())
    with pytest.raises(ValueError, match="distractors"):
        scene_for_episode({**episode.attrs, "distractors": 1.5})
    # A drawer trial's stand moves and slides too (its demonstrations' stand stays where it is).
    drawer = {"task": "drawer", "object": "foam_ball", "seed": 3, "stand_offset": [0.02, 0.0], "nudge_mm": 20.0}
    plant, _, _ = AddStationPlant(DiagramBuilder(), StationConfig(), scene_for_episode(drawer), ("follower",))
    assert plant.HasJointNamed(STAND_JOINT)


@pytest.mark.slow
def test_a_breaking_point_sweep_writes_every_output_and_stops_at_the_first_value_below_its_rate(
    pick_place_collection, tmp_path, capsys
):
    """The oracle redoes the foam ball's demonstration where it was recorded, and misses it 4 cm
    further out (it grasps where the ball was): the sweep stops there and never runs 8 cm."""
    from biact_drake.evaluation.breaking import breaking_record, breaking_table, shift_points
    from biact_drake.evaluation.study import main, plot_shifts
    from biact_drake.evaluation.sweep import unshifted_value

    directory, _, _ = pick_place_collection
    out = tmp_path / "object_x"
    args = ["sweep", "--policy", f"replay:{directory}", "--task", "pick_place", "--objects", "foam_ball"]
    args += ["--vary", "object_x=0,0.04,0.08", "--until-below", "0.9"]
    assert cli.main([*args, "--out", str(out), "--record", "--json"]) == 0
    sweep = json.loads(capsys.readouterr().out)
    assert sweep["factor"] == "object_x" and [row["value"] for row in sweep["values"]] == [0.0, 0.04]
    assert sweep["values"][0]["success"]["total"] == 1.0 and sweep["values"][1]["success"]["total"] == 0.0
    assert sweep["breaking_point"] == 0.04 and sweep["values_asked"] == [0.0, 0.04, 0.08]
    for name in ("sweep.json", "sweep.csv", "sweep.md", "sweep.png"):
        assert (out / name).stat().st_size > 0
    assert "Breaking point (total success below 90 %): 0.04" in (out / "sweep.md").read_text()
    for value in ("0", "0.04"):
        assert (out / f"object_x_{value}" / "results.json").is_file()
        # --record: each value's trials as episode files beside its results.
        assert len(list((out / f"object_x_{value}" / "trials").glob("*.hdf5"))) == 1
    assert not (out / "object_x_0.08").exists()
    assert cli.main([*args, "--until-below", "1.5", "--out", str(tmp_path / "x")]) == 2
    assert "--until-below must be a success rate in (0, 1]" in capsys.readouterr().err

    # The study's file of breaking points: each variant's sweeps, their table and figure.
    record = breaking_record({"A": [out], "B": [out]}, "the oracle, foam ball")
    sweep_a = record["variants"]["A"]["sweeps"][0]
    assert record["threshold"] == 0.9 and sweep_a["breaking_point"] == 0.04 and sweep_a["objects"] == ["foam_ball"]
    # The oracle runs the episodes' own seeds: no evaluation seed set.
    assert sweep_a["eval_seed_set"] is None and len(sweep_a["points"]) == 2
    table = breaking_table(record)
    assert "| object offset x (m) | 0, 0.04, 0.08 | **0.04** (0) | **0.04** (0) |" in table
    assert plot_shifts(record, tmp_path / "breaking.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["--breaking", str(tmp_path / "b.json"), "the oracle", f"A={out}", f"B={out}"]) == 0
    assert json.loads((tmp_path / "b.json").read_text())["variants"]["B"]["sweeps"][0]["breaking_point"] == 0.04
    # With each variant's unshifted run (here the sweep's own value 0): the table says it, and the
    # figure's curves start from it at the factor's unshifted value.
    baseline = str(out / "object_x_0" / "results.json")
    assert main(["--breaking", str(tmp_path / "b.json"), "the oracle", "--baseline", f"A={baseline}",
                 f"A={out}", f"B={out}"]) == 0  # fmt: skip
    with_baseline = json.loads((tmp_path / "b.json").read_text())
    assert with_baseline["variants"]["A"]["baseline"]["success"]["total"] == 1.0
    assert "baseline" not in with_baseline["variants"]["B"]
    assert breaking_table(with_baseline).endswith("Unshifted: A 100 %.")
    first = shift_points(with_baseline)["variants"]["A"][0]
    assert (first["value"], first["trials"]) == (unshifted_value("object_x"), 1) == (0.0, 1)
    assert unshifted_value("light") == unshifted_value("mass") == 1.0
    # Gathered after an earlier file (its directories gone): its other sweeps first, this one replaced.
    earlier = json.loads((tmp_path / "b.json").read_text())
    for variant in earlier["variants"].values():
        variant["policy"] = Path(variant["policy"]).name  # as committed: not the sweep's absolute path
        variant["sweeps"] = [{**variant["sweeps"][0], "sweep": "mass"}, {**variant["sweeps"][0], "breaking_point": 9}]
    (tmp_path / "earlier.json").write_text(json.dumps(earlier))
    assert main(["--breaking", str(tmp_path / "c.json"), "", "--keep", str(tmp_path / "earlier.json"),
                 f"A={out}", f"B={out}"]) == 0  # fmt: skip
    gathered = json.loads((tmp_path / "c.json").read_text())["variants"]["A"]
    assert [s["sweep"] for s in gathered["sweeps"]] == ["mass", "object_x"]
    assert gathered["sweeps"][1]["breaking_point"] == 0.04 and gathered["baseline"]["trials"] == 1  # kept
    with pytest.raises(ValueError, match="policy"):
        earlier["variants"]["A"]["policy"] = "other.pt"
        breaking_record({"A": [out], "B": [out]}, "", earlier)
    with pytest.raises(ValueError, match="not a breaking-point sweep"):
        (out / "sweep.json").write_text(json.dumps({k: v for k, v in sweep.items() if k != "until_below"}))
        breaking_record({"A": [out]}, "")
    assert parse_vary("mass=0.5,2") == ("mass", [0.5, 2.0])
    assert cli.main(["sweep", "--policy", "x", "--task", "pick_place", "--vary", "wind=1"]) == 2
    assert "unknown factor 'wind'" in capsys.readouterr().err
