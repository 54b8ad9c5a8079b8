"""Evaluation: the oracle redoes demonstrations, trials are reproducible, outputs and errors are clear."""

from __future__ import annotations

import dataclasses as dc
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from policy_support import tiny_config
from pydrake.systems.analysis import Simulator

from biact_drake import cli
from biact_drake import evaluation as ev
from biact_drake.autonomy.config import ExecutionConfig
from biact_drake.autonomy.station import MakeAutonomousStation
from biact_drake.evaluation import runs as runs_module
from biact_drake.evaluation import trial as trial_module
from biact_drake.policy.inference import ActPolicy
from biact_drake.policy.train import train
from biact_drake.station.config import CameraConfig, StationConfig
from biact_drake.tasks import get_task

pytestmark = pytest.mark.usefixtures("torch_single_thread")


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoint):
    return tiny_checkpoint


def test_the_oracle_redoes_every_demonstration(pick_place_collection, oracle_trials):
    _, _, summaries = pick_place_collection
    results, again = oracle_trials["serial"], oracle_trials["pool"]
    demonstrated = {s.index: s.stages for s in summaries}
    assert len(results) == 2
    # The same seeds again, in two worker processes: the same trials, every field but the wall time,
    # and every stage passed (so the comparison covers the stages, not only failures).
    for first, second in zip(results, again, strict=True):
        assert dc.replace(first, wall_seconds=0.0) == dc.replace(second, wall_seconds=0.0)
    for result in results:
        assert result.stages == demonstrated[result.index] == {"pick": True, "move": True, "place": True}
        assert result.held_steps == 0 and result.renders == 0
        # The follower redoes the demonstration's motion within a few milliradians. The gripper lags
        # a little where the scripted hand opened it faster than the motor's 4.8 rad/s, which the
        # command's velocity bound keeps to.
        assert max(result.tracking_rms_rad[:-1]) < 0.02 and result.tracking_rms_rad[-1] < 0.15
        assert result.max_current_ratio < 1.0
        assert result.first_success_s == pytest.approx(result.duration_s)  # the oracle: judged at its end


def test_a_success_the_policy_undoes_is_reported_as_undone(pick_place_collection):
    """A demonstration played forward and then backward (θ reversed, ω negated: the arm comes back,
    closes on the placed ball and carries it to the stand) was a success once and is not at the
    end: first_success_s says when, the summary counts it as undone, the table says so."""
    from biact_drake.autonomy.oracle import ReplayPolicy
    from biact_drake.data.episodes import read_episode

    directory, _, _ = pick_place_collection
    job = ev.plan_replay(directory, "pick_place")[0]
    demonstration = read_episode(job.episode, images=False)
    backward = demonstration.action[::-1].copy()
    backward[:, 5:10] *= -1.0
    policy = ReplayPolicy(np.concatenate([demonstration.action, backward]), name="forward, then backward")
    duration = 2 * len(demonstration) / float(demonstration.attrs["record_rate_hz"])
    setup = ev.EvalSetup(policy="forward-backward", task="pick_place", time_cap=duration)
    result = ev.run_trial(setup, job, policy)
    assert result.stages["pick"] and result.stages["move"] and not result.stages["place"]
    assert result.first_success_s is not None
    # Placed during the forward half (before the swing home), taken away in the backward half.
    assert 3.0 < result.first_success_s <= len(demonstration) / 100 < result.duration_s
    summary = ev.summarize_trials([result])
    assert summary["undone"]["trials"] == 1 and summary["undone"]["by_object"] == {job.object_name: 1}
    assert "1 trial(s) succeeded at some moment" in ev.results_table(summary)
    # Trials written by an older version carry no first_success_s: no undone figure from them.
    older = dc.replace(result, stages={"pick": True, "move": True, "place": True}, first_success_s=None)
    assert ev.summarize_trials([older, result])["undone"] is None


def test_the_oracle_takes_the_demonstrations_of_the_objects_and_count_asked_for(pick_place_collection):
    directory, _, _ = pick_place_collection
    every = ev.plan_replay(directory, "pick_place")
    names = sorted({job.object_name for job in every})
    (first,) = ev.plan_replay(directory, "pick_place", objects=[names[0]], per_object=1)
    assert first.object_name == names[0] and first.index == 0
    assert first.episode == next(job.episode for job in every if job.object_name == names[0])
    assert len(ev.plan_replay(directory, "pick_place", per_object=1)) == len(names)
    with pytest.raises(ev.EvaluationError, match="no episodes of \\['glue_jar'\\]"):
        ev.plan_replay(directory, "pick_place", objects=["glue_jar"])
    with pytest.raises(ev.EvaluationError, match="--trials must be >= 1"):
        ev.plan_replay(directory, "pick_place", per_object=0)


def test_a_trained_policy_drives_the_station_and_foreign_cameras_are_refused(checkpoint):
    policy = ActPolicy.load(checkpoint)
    assert policy.training_data["task"] == "pick_place"
    assert policy.training_data["image_size"]["gripper"] == [96, 128]
    cameras = ev.check_cameras(policy, None)
    assert (cameras.height, cameras.width) == (96, 128)
    task = get_task("pick_place")
    station = MakeAutonomousStation(
        StationConfig(),
        policy=policy,
        execution=ExecutionConfig(mode="ensemble"),
        scene=task.make_scene(
            "canele", task.object_pose("canele", ev.EVAL_SEED_BASE, StationConfig().initial_positions)
        ),
        cameras=cameras,
    )
    simulator = Simulator(station)
    simulator.AdvanceTo(1.0)
    counts = station.GetSubsystemByName("policy").counts(simulator.get_context())
    assert counts["queries"] == counts["renders"] == 100
    with pytest.raises(ev.EvaluationError, match=r"height 48 vs trained 96"):
        ev.check_cameras(policy, CameraConfig(height=48, width=64))
    moved = CameraConfig(height=96, width=128, overhead_position=[0.6, -0.4, 0.5])
    with pytest.raises(ev.EvaluationError, match="overhead_position"):
        ev.check_cameras(policy, moved)


def _eval(*args: str) -> int:
    return cli.main(["eval", *args])


def test_a_policy_with_a_done_head_stops_itself_in_a_trial(pick_place_collection, tmp_path):
    directory, _, _ = pick_place_collection
    config = tiny_config(image_height=96, image_width=128, steps=2, val_every=2, chunk_size=20, done_seconds=0.5)
    path = train(directory, config, tmp_path, progress=False, log=lambda _: None).last
    (job,) = ev.plan_trials("pick_place", ["foam_ball"], 1, 0)
    results = {}
    # A threshold any probability passes: the real policy's probabilities reach the stop rule.
    for stop_when_done in (True, False):
        execution = ExecutionConfig(
            mode="ensemble", done_threshold=1e-9, stop_when_done=stop_when_done, done_after_motion_rad=0.0
        )
        setup = ev.EvalSetup(policy=str(path), task="pick_place", execution=execution, time_cap=0.5)
        results[stop_when_done] = ev.run_trial(setup, job)
    assert results[True].done_s == pytest.approx(0.19)  # confirmed after 0.2 s (20 steps)
    assert results[True].done_armed_s == 0.0 and results[False].done_armed_s is None
    assert results[True].queries == 20 and results[True].held_steps == 0
    assert results[False].done_s is None and results[False].queries == 50
    summary = ev.summarize_trials([results[True]])
    assert summary["stopped_done"] == {"trials": 1, "successes": 0, "mean_done_s": pytest.approx(0.19)}
    assert "stopped itself in 1 trial(s)" in ev.results_table(summary)
    # The probe reads the head along a recorded episode: the probability at each query's step.
    from biact_drake.data.episodes import read_episode
    from biact_drake.policy.probe import plan_along, plan_summary

    _, jobs, _ = pick_place_collection
    episode = read_episode(jobs[0].path)
    policy = ActPolicy.load(path)
    plans = plan_along(policy, episode, every_s=2.0)
    frames = {c: episode.images[c][plans[1].index] for c in policy.cameras}
    chunk, done = policy.predict_with_done(episode.follower[plans[1].index], frames)
    np.testing.assert_array_equal(plans[1].chunk, chunk)
    np.testing.assert_array_equal(plans[1].done, done)
    rows = plan_summary(episode, plans, "gripper")
    assert rows[1]["done_first"] == done[0] and rows[1]["done_max"] == done.max()


def test_eval_writes_every_output_and_the_same_seed_gives_the_same_result(checkpoint, tmp_path, capsys):
    common = ["--policy", str(checkpoint), "--task", "pick_place", "--objects", "canele", "--trials", "2"]
    common += ["--time-cap", "1.0", "--json"]
    assert _eval(*common, "--out", str(tmp_path / "a"), "--record") == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["trials"] == 2 and set(summary["success"]) == {"pick", "move", "place", "total"}
    assert set(summary["success_by_object"]) == {"canele"}
    assert {"held_steps", "max_current_ratio", "min_joint_margin_rad"} <= summary.keys()
    for name in ("results.json", "results.md", "results.csv", "results.png"):
        assert (tmp_path / "a" / name).stat().st_size > 0, name
    meta = json.loads((tmp_path / "a" / "results.json").read_text())["meta"]
    assert meta["drake"][0].isdigit() and meta["torch"].startswith("2.") and len(meta["git_revision"]) >= 7
    trials = sorted((tmp_path / "a" / "trials").glob("*.hdf5"))
    assert len(trials) == 2
    from biact_drake.data.episodes import read_episode

    episode = read_episode(trials[0])
    assert episode.attrs["station_mode"] == "autonomous" and episode.attrs["object"] == "canele"
    assert len(episode) == 101 and episode.images["overhead"].shape[1:] == (96, 128, 3)  # t = 0 … 1 s
    assert episode.plant_positions is not None

    assert _eval(*common, "--out", str(tmp_path / "b")) == 0
    first_wall = json.loads(capsys.readouterr().out)["wall_seconds"]
    # A resumed evaluation keeps both trials, runs none, and reports the first run's time, not 0.
    assert _eval(*common, "--out", str(tmp_path / "b"), "--resume") == 0
    resumed = json.loads(capsys.readouterr().out)
    assert resumed["trials"] == 2 and resumed["wall_seconds"] == pytest.approx(first_wall)
    a, b = (json.loads((tmp_path / d / "results.json").read_text())["trials"] for d in ("a", "b"))
    assert [t["seed"] for t in a] == [t["seed"] for t in b] == [ev.EVAL_SEED_BASE, ev.EVAL_SEED_BASE + 1]
    for ta, tb in zip(a, b, strict=True):  # the whole trial, bit for bit, but its wall time and file
        assert {k: v for k, v in ta.items() if k not in ("wall_seconds", "episode")} == {
            k: v for k, v in tb.items() if k not in ("wall_seconds", "episode")
        }
    assert _eval("--compare", str(tmp_path / "a"), str(tmp_path / "b")) == 0
    table = capsys.readouterr().out
    assert "| canele |" in table and " / " in table


def test_a_resumed_evaluation_matches_kept_trials_by_object_and_seed(checkpoint, tmp_path, capsys):
    out = tmp_path / "e"
    common = ["--policy", str(checkpoint), "--task", "pick_place", "--trials", "1", "--time-cap", "0.5"]
    common += ["--json", "--out", str(out)]
    assert _eval(*common, "--objects", "canele") == 0
    first = json.loads(capsys.readouterr().out)
    # Another list puts the canelé's trial at index 1 and the glue jar's at 0: the canelé is kept,
    # the glue jar runs, and neither is reported as the other.
    assert _eval(*common, "--objects", "glue_jar,canele", "--resume") == 0
    resumed = json.loads(capsys.readouterr().out)
    assert resumed["trials_by_object"] == {"glue_jar": 1, "canele": 1}
    trials = json.loads((out / "results.json").read_text())["trials"]
    assert [(t["index"], t["object_name"]) for t in trials] == [(0, "glue_jar"), (1, "canele")]
    assert trials[1]["wall_seconds"] == first["trial_wall_seconds"]  # kept, not run again
    lines = [json.loads(line) for line in (out / ev.TRIALS_LOG).read_text().splitlines()]
    assert [line.get("object_name") for line in lines if runs_module.ELAPSED not in line][1:] == ["canele", "glue_jar"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--objects", "teapot"], "unknown objects ['teapot']"),
        (["--trials", "0"], "--trials must be > 0"),
        (["--task", "drawer"], "trained on the task 'pick_place', not 'drawer'"),
    ],
)
def test_eval_errors_are_one_line(checkpoint, tmp_path, capsys, args, message):
    base = {"--policy": str(checkpoint), "--task": "pick_place", "--out": str(tmp_path)}
    for flag, value in zip(args[::2], args[1::2], strict=True):
        base[flag] = value
    assert _eval(*[item for pair in base.items() for item in pair]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_eval_refuses_missing_foreign_and_empty_inputs(tmp_path, capsys):
    foreign = tmp_path / "foreign.pt"
    foreign.write_bytes(b"not a checkpoint")
    (tmp_path / "empty").mkdir()
    cases = [
        (["--policy", str(tmp_path / "missing.pt")], "no checkpoint at"),
        (["--policy", str(foreign)], "not a readable policy checkpoint"),
        (["--policy", f"replay:{tmp_path / 'empty'}"], "no episode files"),
    ]
    for args, message in cases:
        assert _eval(*args, "--task", "pick_place", "--out", str(tmp_path / "out")) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err


def test_select_ranks_a_runs_checkpoints_on_the_trained_objects_at_another_seed_set(checkpoint, tmp_path, capsys):
    from biact_drake.evaluation.selection import SelectionError, candidate_checkpoints

    run = checkpoint.parent
    snapshots = [run / "snapshots" / "step_000010.pt", run / "snapshots" / "step_000020.pt"]
    assert candidate_checkpoints([run]) == [*snapshots, run / "best.pt"]
    with pytest.raises(SelectionError, match="holds no checkpoints"):
        candidate_checkpoints([tmp_path])
    out = tmp_path / "select"
    args = ["select", *map(str, snapshots), "--task", "pick_place", "--trials", "1", "--time-cap", "0.5"]
    assert cli.main([*args, "--out", str(out), "--json"]) == 0
    selection = json.loads(capsys.readouterr().out)
    assert [c["step"] for c in selection["candidates"]] == [10, 20]
    trained = ["foam_ball", "softball"]  # the collection's objects, not all nine
    for candidate in selection["candidates"]:
        assert sorted(candidate["total_by_object"]) == trained and candidate["trials"] == 2
        trials = json.loads((out / candidate["name"] / "results.json").read_text())["trials"]
        assert {t["seed"] // 100000 for t in trials} == {(ev.EVAL_SEED_BASE // 100000) + 1}  # seed set 1
    assert selection["selected"] == str(snapshots[1])  # the tiny policy places nothing: a tie, the later one
    assert "(selected)" in (out / "selection.md").read_text()
    assert cli.main(["select", str(checkpoint), str(checkpoint), "--task", "pick_place", "--out", str(out)]) == 2
    assert "share a name" in capsys.readouterr().err


def test_select_ranks_candidates_by_their_total_success(checkpoint, pick_place_collection, tmp_path):
    """Candidates that score differently: the one that places more is chosen, before or after
    the other (the tie-break, the later candidate, does not decide)."""
    from biact_drake.evaluation.selection import select_checkpoint

    directory, _, _ = pick_place_collection
    run = checkpoint.parent
    early, late = run / "snapshots" / "step_000010.pt", run / "snapshots" / "step_000020.pt"
    oracle = ev.EvalSetup(policy=f"replay:{directory}", task="pick_place")  # places its demonstration
    jobs = ev.plan_replay(directory, "pick_place")[:1]
    tiny = ev.EvalSetup(policy=str(checkpoint), task="pick_place", time_cap=0.3)  # places nothing
    tiny_jobs = ev.plan_trials("pick_place", [jobs[0].object_name], 1, seed=1)
    for placing in (early, late):

        def setup_and_jobs(path, placing=placing):
            return (oracle, jobs) if path == placing else (tiny, tiny_jobs)

        selection = select_checkpoint([early, late], setup_and_jobs, tmp_path / placing.stem, seed=1)
        assert [c["total"] for c in selection["candidates"]] == ([1.0, 0.0] if placing == early else [0.0, 1.0])
        assert selection["selected"] == str(placing)


def test_trial_seeds_are_disjoint_from_collection_seeds():
    jobs = ev.plan_trials("pick_place", ["softball", "canele"], 3, seed=2)
    assert [j.seed for j in jobs] == [ev.EVAL_SEED_BASE + 200000 + j for j in (0, 1, 2)] * 2
    assert all(j.seed >= ev.EVAL_SEED_BASE > 100000 * 9999 + 99999 for j in jobs)
    with pytest.raises(ev.EvaluationError, match="training seeds"):
        ev.plan_trials("pick_place", ["softball"], 2, training_seeds=[ev.EVAL_SEED_BASE + 1])


def test_run_shows_one_trial_and_saves_a_replay_page(checkpoint, tmp_path):
    html = tmp_path / "run.html"
    result = subprocess.run(
        [sys.executable, "-m", "biact_drake.cli", "run", "--policy", str(checkpoint), "--object", "canele"]
        + ["--time-cap", "2", "--html", str(html), "--json"],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        check=False,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert set(summary["stages"]) == {"pick", "move", "place"} and summary["object"] == "canele"
    assert html.read_text().startswith("<!DOCTYPE html>")
    assert np.isfinite(summary["max_current_ratio"])


def test_the_probe_fit_compares_plans_with_the_recorded_commands(checkpoint, pick_place_collection, capsys):
    from biact_drake.data.episodes import read_episode
    from biact_drake.policy.checkpoint import load_checkpoint
    from biact_drake.policy.probe import Plan, ProbeError, output_names, plan_error

    _, jobs, _ = pick_place_collection
    episode = read_episode(jobs[0].path, images=False)
    k, n = 20, len(episode)
    # Plans that are the recorded commands have no error; one 0.1 rad off in the elbow θ has 0.1
    # there, also scaled; the steps a plan runs past the episode's end are not compared.
    exact = [Plan(i, i / 100, episode.action[i : i + k].copy()) for i in (0, 300, 600)]
    last = np.concatenate([episode.action[n - 5 :], np.full((k - 5, 15), 1e3)])
    exact.append(Plan(n - 5, (n - 5) / 100, last))
    np.testing.assert_allclose(plan_error([(episode, exact)]), 0.0, atol=1e-12)
    off = [Plan(p.index, p.time_s, p.chunk.copy()) for p in exact]
    for plan in off:
        plan.chunk[:, 2] += 0.1
    error = plan_error([(episode, off)])
    assert error[2] == pytest.approx(0.1) and np.abs(np.delete(error, 2)).max() < 1e-12
    scale = np.full(15, 0.5)
    assert plan_error([(episode, off), (episode, exact)], scale)[2] == pytest.approx(0.1)  # pooled: half off
    assert output_names(15)[2] == "theta_elbow" and output_names(10)[-1] == "omega_gripper"
    with pytest.raises(ProbeError, match="no plans"):
        plan_error([(episode, [])])

    paths = [str(job.path) for job in jobs]
    assert cli.main(["probe", *paths, "--policy", str(checkpoint), "--every", "1", "--fit", "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)["fit"][Path(checkpoint).stem]
    assert list(fit["error"]) == output_names(15) and all(np.isfinite(v) and v > 0 for v in fit["error"].values())
    held_out = len(load_checkpoint(checkpoint).training["val_episodes"])
    assert fit["held_out"] == held_out and fit["held_out"] + fit["trained_on"] == 2
    assert cli.main(["probe", *paths, "--policy", str(checkpoint)]) == 2  # the plan table is per episode
    assert cli.main(["probe", paths[0], "--policy", str(checkpoint), "--fit", "--plot", "x.png"]) == 2


def test_probe_plans_from_recorded_moments_and_scales_the_force_input(checkpoint, pick_place_collection, tmp_path):
    from biact_drake.data.episodes import read_episode
    from biact_drake.policy.probe import ProbeError, plan_along, plan_summary

    _, jobs, _ = pick_place_collection
    episode = read_episode(jobs[0].path)
    policy = ActPolicy.load(checkpoint)
    plans = plan_along(policy, episode, every_s=2.0, start_s=0.5)
    assert [p.index for p in plans] == list(range(50, len(episode), 200))
    third = plans[2]
    direct = policy.predict(episode.follower[third.index], {c: episode.images[c][third.index] for c in policy.cameras})
    np.testing.assert_array_equal(third.chunk, direct)
    assert third.chunk.shape == (policy.chunk_size, 15)
    # Without its force input a Bi-ACT policy plans from [θ, ω, 0].
    blind = plan_along(policy, episode, every_s=2.0, start_s=0.5, force_scale=0.0)[2]
    state = episode.follower[third.index].copy()
    state[10:] = 0.0
    direct = policy.predict(state, {c: episode.images[c][third.index] for c in policy.cameras})
    np.testing.assert_array_equal(blind.chunk, direct)
    assert not np.array_equal(blind.chunk, third.chunk)
    rows = plan_summary(episode, plans, "gripper")
    assert rows[2]["angle_rad"] == episode.follower[third.index, 4]
    assert rows[2]["plan_min_rad"] == third.chunk[:, 4].min() <= rows[2]["plan_first_rad"]
    with pytest.raises(ProbeError, match="before the first query"):
        plan_along(policy, episode, start_s=100.0)
    with pytest.raises(ProbeError, match="no frames"):
        plan_along(policy, read_episode(jobs[0].path, images=False))

    csv_path, png = tmp_path / "plans.csv", tmp_path / "plans.png"
    args = ["probe", str(jobs[0].path), "--policy", str(checkpoint), "--policy", str(checkpoint)]
    assert (
        cli.main([*args, "--label", "a", "--label", "b", "--every", "2", "--csv", str(csv_path), "--plot", str(png)])
        == 0
    )
    lines = csv_path.read_text().splitlines()
    assert len(lines) == 1 + 2 * len(range(0, len(episode), 200)) and lines[1].startswith("a,")
    assert png.stat().st_size > 10_000
    assert cli.main([*args, "--label", "a", "--label", "a"]) == 2


def test_a_trial_is_not_at_rest_while_the_followers_gripper_moves():
    """The early end waits for every motor, the gripper too: its plant joint is a finger slide
    whose speed in m/s is a hundredth of the motor's rad/s, so read raw a closing gripper
    (here 1 rad/s, with the arm and object still and every stage done) would count as at rest."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    from biact_drake.core import resources
    from biact_drake.station.arm import ArmJoints

    plant = MultibodyPlant(0.001)
    parser = Parser(plant)
    resources.add_models_package(parser.package_map())
    (instance,) = parser.AddModels(url=resources.model_url("omx_arm.sdf"))
    plant.Finalize()
    arm = ArmJoints.of(plant, instance)
    rate, samples = 100.0, 150
    states = np.zeros((samples, plant.num_positions() + plant.num_velocities()))
    gripper = plant.num_positions() + arm.velocity_indices[-1]
    states[:, gripper] = 1.0 * arm.motor_to_velocity[arm.velocity_indices[-1], -1]  # the motor at 1 rad/s
    positions = np.tile([0.2, 0.0, 0.05], (samples, 1))
    done = {"pick": True, "move": True, "place": True}
    nq = plant.num_positions()
    speeds = arm.motor_velocities(states[:, nq:])
    np.testing.assert_allclose(speeds[:, -1], 1.0)
    assert not trial_module._decided("pick_place", done, positions, speeds, rate)
    states[:, gripper] = 0.0
    assert trial_module._decided("pick_place", done, positions, arm.motor_velocities(states[:, nq:]), rate)


def test_an_evaluation_begun_before_a_config_field_was_added_is_the_same_evaluation():
    from pydrake.common.yaml import yaml_dump_typed

    current = {"execution_config": yaml_dump_typed(ExecutionConfig(mode="ensemble")), "time_cap": None}
    # An execution config as an earlier version wrote it: without the done fields added since.
    before = "\n".join(
        line for line in current["execution_config"].splitlines() if not line.startswith(("stop_when_done", "done_"))
    )
    assert before != current["execution_config"]
    assert ev.signature_differences({**current, "execution_config": before}, current) == []
    other = {**current, "execution_config": yaml_dump_typed(ExecutionConfig(mode="chunk"))}
    assert ev.signature_differences(other, current) == ["execution_config"]
    assert ev.signature_differences({**current, "execution_config": "no_such_field: 1"}, current) == [
        "execution_config"
    ]
    assert ev.signature_differences({**current, "time_cap": 5.0}, current) == ["time_cap"]
