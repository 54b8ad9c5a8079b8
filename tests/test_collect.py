"""Recorded pick-and-place demonstrations: files, resume, the summary, and what the cameras see."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

from biact_drake.data.collect import collect, summarize
from biact_drake.data.episodes import EpisodeFormatError, read_episode
from biact_drake.station.config import CameraConfig, StationConfig
from biact_drake.tasks.pick_place import DURATION_RANGE

CAMERAS = CameraConfig(height=96, width=128)


@pytest.fixture(scope="module")
def collection(pick_place_collection, tmp_path_factory):
    """A private copy of the shared collection: these tests cut and rewrite its files."""
    import shutil

    source, jobs, summaries = pick_place_collection
    out = tmp_path_factory.mktemp("episodes")
    for job in jobs:
        shutil.copy(job.path, out / job.path.name)
    return out, [dc.replace(job, path=out / job.path.name) for job in jobs], summaries


def test_collected_episodes_succeed_and_last_like_the_papers(collection):
    out, jobs, summaries = collection
    summary = summarize(summaries, 1.0)
    assert summary["episodes"] == summary["new_episodes"] == 2
    assert summary["success"] == {"pick": 1.0, "move": 1.0, "place": 1.0}
    for s in summaries:
        assert DURATION_RANGE[0] <= s.duration <= DURATION_RANGE[1]
        assert s.steps == pytest.approx(s.duration * 100, abs=2)
    episode = read_episode(jobs[0].path)
    assert episode.attrs["task"] == "pick_place" and episode.attrs["object"] == "softball"
    assert episode.attrs["success_place"]
    assert episode.images["gripper"].shape == (len(episode), 96, 128, 3)


def test_collection_resumes_and_redoes_a_cut_off_file(collection):
    out, jobs, _ = collection
    again = list(collect(jobs, StationConfig(), CAMERAS))
    assert not any(s.new for s in again)  # both kept
    data = jobs[1].path.read_bytes()
    jobs[1].path.write_bytes(data[: len(data) // 2])  # cut off mid-write
    with pytest.raises(EpisodeFormatError):
        read_episode(jobs[1].path)
    redone = {s.index: s for s in collect(jobs, StationConfig(), CAMERAS)}
    assert not redone[0].new and redone[1].new
    assert read_episode(jobs[1].path).attrs["object"] == "foam_ball"


def test_cameras_see_the_scene_and_the_held_object(collection):
    _, jobs, _ = collection
    episode = read_episode(jobs[0].path)  # the softball
    for name, frames in episode.images.items():
        assert frames.std() > 10, name  # not blank
    gripper = episode.images["gripper"].astype(float)
    h, w = gripper.shape[1:3]
    centre = gripper[:, h // 3 : 2 * h // 3, w // 3 : 2 * w // 3]
    # Before the approach the object is far below the wrist camera; while it is carried it sits
    # between the fingers, in the middle of the picture.
    before = centre[50].mean(axis=2)
    during = centre[int(5.0 * 100)].mean(axis=2)
    assert np.abs(during - before).mean() > 15


def test_a_kept_file_must_belong_to_this_collection(collection):
    """Resume keeps only files of the same collection: another seed, image size or task is an error."""
    from biact_drake.data.collect import CollectionMismatchError, plan_collection

    out, jobs, _ = collection
    with pytest.raises(CollectionMismatchError, match=r"episode_000_softball\.hdf5.*seed is 0, this job's 700000"):
        list(
            collect(plan_collection("pick_place", ["softball", "foam_ball"], 2, out, seed=7), StationConfig(), CAMERAS)
        )
    with pytest.raises(CollectionMismatchError, match=r"camera_config is 'height: 96', this job's 'height: 48'"):
        list(collect(jobs, StationConfig(), CameraConfig(height=48, width=64)))
    # The drawer's file names equal pick-and-place's: the task tells them apart.
    drawer_jobs = plan_collection("drawer", ["softball", "foam_ball"], 2, out)
    assert [j.path for j in drawer_jobs] == [j.path for j in jobs]
    with pytest.raises(CollectionMismatchError, match="task is 'pick_place', this job's 'drawer'"):
        list(collect(drawer_jobs, StationConfig(), CAMERAS))
    full = plan_collection("pick_place", ["softball", "foam_ball"], 2, out, grasp_opening="full")
    with pytest.raises(CollectionMismatchError, match="grasp_opening is 'fitted', this job's 'full'"):
        list(collect(full, StationConfig(), CAMERAS))


def test_random_object_colors_are_drawn_per_episode_and_belong_to_the_collection(collection):
    """``object_colors="random"``: a colour per episode from the seed and index, in range, the same
    on every plan; a kept file with the object's own colour belongs to another collection."""
    from biact_drake.data.collect import RANDOM_COLOR_RANGE, CollectionMismatchError, plan_collection
    from biact_drake.data.describe import describe_episodes

    out, jobs, _ = collection
    plan = plan_collection("pick_place", ["softball", "foam_ball"], 6, out, object_colors="random")
    colors = np.array([job.object_color for job in plan])
    assert colors.shape == (6, 3) and len({tuple(c) for c in colors}) == 6
    assert RANDOM_COLOR_RANGE[0] <= colors.min() and colors.max() <= RANDOM_COLOR_RANGE[1]
    again = plan_collection("pick_place", ["softball", "foam_ball"], 6, out, object_colors="random")
    assert [job.object_color for job in again] == [job.object_color for job in plan]
    other_seed = plan_collection("pick_place", ["softball", "foam_ball"], 6, out, seed=1, object_colors="random")
    assert other_seed[0].object_color != plan[0].object_color
    assert all(job.object_color is None for job in jobs)
    with pytest.raises(CollectionMismatchError, match=r"object_color is 'own', this job's \[0\."):
        list(collect(plan[:2], StationConfig(), CAMERAS))
    with pytest.raises(ValueError, match="--object-colors must be one of own, random"):
        plan_collection("pick_place", ["softball"], 1, out, object_colors="rainbow")
    assert [e["object_color"] for e in describe_episodes([job.path for job in jobs])["episodes"]] == ["own", "own"]


def test_the_teleoperation_station_paints_the_object_in_the_images_only():
    """The bilateral station's ``object_color`` repaints the object in what the cameras see,
    as the autonomous station's perturbation does; the plant is the same."""
    from biact_drake.station.builders import MakeBilateralStation
    from biact_drake.station.cameras import rgb_array
    from biact_drake.tasks import get_task

    task = get_task("pick_place")
    config = StationConfig()
    pose = task.object_pose("foam_ball", 3, config.initial_positions)
    images, states = [], []
    for color in (None, (0.0, 0.0, 1.0)):
        station = MakeBilateralStation(
            config,
            scene=task.make_scene("foam_ball", pose),
            cameras=CameraConfig(height=48, width=64),
            object_color=color,
        )
        context = station.CreateDefaultContext()
        images.append(rgb_array(station.GetOutputPort("overhead_image").Eval(context)).astype(int))
        states.append(station.GetOutputPort("plant_state").Eval(context))
    own, blue = images
    changed = np.abs(blue - own).sum(-1) > 30
    assert 0 < changed.mean() < 0.05  # the ball, not the scene
    assert np.median(blue[changed][:, 2] - blue[changed][:, 0]) > 50  # the yellow ball painted blue
    np.testing.assert_array_equal(*states)
    with pytest.raises(ValueError, match="object_color"):
        MakeBilateralStation(config, object_color=(0.5, 2.0, 0.0))


def test_an_array_attribute_is_compared_and_read_as_a_list(collection, tmp_path):
    """A foreign file whose seed is an array is refused by name (not a numpy truth-value error),
    and reading it gives the list, as collection and training compare it."""
    import shutil

    import h5py

    from biact_drake.data.collect import CollectionMismatchError, existing_summary, job_attributes
    from biact_drake.data.config import RecorderConfig

    _, jobs, _ = collection
    job = dc.replace(jobs[0], path=tmp_path / jobs[0].path.name)
    shutil.copy(jobs[0].path, job.path)
    with h5py.File(job.path, "a") as f:
        f.attrs["seed"] = np.array([0, 0])
    with pytest.raises(CollectionMismatchError, match=r"seed is \[0, 0\], this job's 0"):
        existing_summary(job, job_attributes(job, StationConfig(), CAMERAS, RecorderConfig()))
    assert read_episode(job.path, images=False).attrs["seed"] == [0, 0]


def test_files_recorded_before_a_config_field_existed_are_kept(collection, tmp_path):
    """A field added later with the old behaviour as its default, or Meshcat's view, keeps a file;
    a changed control gain does not."""
    import shutil

    import h5py
    import yaml
    from pydrake.common.yaml import yaml_dump

    from biact_drake.data.collect import CollectionMismatchError, existing_summary, job_attributes
    from biact_drake.data.config import RecorderConfig

    _, jobs, _ = collection
    job = dc.replace(jobs[0], path=tmp_path / jobs[0].path.name)
    shutil.copy(jobs[0].path, job.path)
    with h5py.File(job.path, "a") as f:
        old = yaml.safe_load(f.attrs["station_config"])
        del old["controller"]["communication_delay"], old["view_position"]
        f.attrs["station_config"] = yaml_dump(old)
        del f.attrs["grasp_opening"]  # recorded before the option existed: fitted
        del f.attrs["touch_rate"]  # ... and before grip_by_feel's gentle touch: none
    config = StationConfig()
    config.view_target = [0.0, 0.0, 0.0]
    assert existing_summary(job, job_attributes(job, config, CAMERAS, RecorderConfig())) is not None
    config.controller.position_gain = [300.0] * 5
    with pytest.raises(CollectionMismatchError, match=r"position_gain: \[400.0.*this job's 'position_gain: \[300.0"):
        existing_summary(job, job_attributes(job, config, CAMERAS, RecorderConfig()))
    with h5py.File(job.path, "a") as f:
        f.attrs["touch_rate"] = 0.1  # a demonstrator that touched gently is another collection's
    with pytest.raises(CollectionMismatchError, match="touch_rate is 0.1, this job's 0.0"):
        existing_summary(job, job_attributes(job, StationConfig(), CAMERAS, RecorderConfig()))
    with h5py.File(job.path, "a") as f:
        del f.attrs["touch_rate"]
        f.attrs["station_config"] = "time_step: [0.001"  # not YAML: foreign, never a crash
    with pytest.raises(CollectionMismatchError, match="station_config is 'time_step"):
        existing_summary(job, job_attributes(job, StationConfig(), CAMERAS, RecorderConfig()))


def test_training_compares_recorded_configs_as_the_collection_does(collection, tmp_path):
    """A folder that mixes files recorded before and after a config field existed trains (the
    collection keeps such files); one that mixes control gains does not."""
    import shutil

    import h5py
    import yaml
    from pydrake.common.yaml import yaml_dump

    from biact_drake.data.describe import MixedEpisodesError, describe_episodes

    _, jobs, _ = collection
    for job in jobs:
        shutil.copy(job.path, tmp_path / job.path.name)
    paths = sorted(tmp_path.glob("*.hdf5"))
    with h5py.File(paths[1], "a") as f:
        old = yaml.safe_load(f.attrs["station_config"])
        del old["controller"]["communication_delay"], old["view_position"]
        f.attrs["station_config"] = yaml_dump(old)
    assert describe_episodes(paths)["task"] == "pick_place"
    with h5py.File(paths[1], "a") as f:
        old["controller"]["position_gain"] = [300.0] * 5
        f.attrs["station_config"] = yaml_dump(old)
    with pytest.raises(MixedEpisodesError, match="mix station_config"):
        describe_episodes(paths)


def test_training_refuses_a_folder_that_mixes_tasks_or_image_sizes(collection, tmp_path):
    import shutil

    import h5py

    from biact_drake.data.describe import MixedEpisodesError, describe_episodes
    from biact_drake.data.episodes import write_episode

    out, jobs, _ = collection
    described = describe_episodes([j.path for j in jobs])
    assert described["task"] == "pick_place" and described["objects"] == ["foam_ball", "softball"]
    assert [e["seed"] for e in described["episodes"]] == [0, 1]

    mixed = tmp_path / "tasks"
    mixed.mkdir()
    for job in jobs:
        shutil.copy(job.path, mixed / job.path.name)
    with h5py.File(mixed / jobs[1].path.name, "a") as f:
        f.attrs["task"] = "drawer"
    with pytest.raises(MixedEpisodesError, match="mix task"):
        describe_episodes(sorted(mixed.glob("*.hdf5")))

    sizes = tmp_path / "sizes"
    sizes.mkdir()
    shutil.copy(jobs[0].path, sizes / jobs[0].path.name)
    small = read_episode(jobs[1].path)
    small.images = {name: frames[:, ::2, ::2].copy() for name, frames in small.images.items()}
    write_episode(sizes / jobs[1].path.name, small)
    with pytest.raises(MixedEpisodesError, match="mix image_size"):
        describe_episodes(sorted(sizes.glob("*.hdf5")))


def test_a_stand_spread_and_a_nudge_move_each_demonstration_and_the_oracle_redoes_it_so(collection, tmp_path):
    """``stand_spread``: each episode's stand (with the object on it and the operator's approach)
    moved by an offset from the seed and index, within the disc. ``nudge_mm``: each episode's
    object nudged with its stand during the approach (up to the collection's distance, from the
    seed and index), the operator re-grasping it where it went (blind to a 30 mm nudge, it grasps
    air on all nine objects: docs/study/12). One episode with both: the demonstration still places
    the object, the file records both, the replay scene puts the stand where it started and its
    slide moved by the nudge, and the oracle, redoing the episode moved and nudged the same way,
    places it too (it misses an object 4 cm off where it grasps: test_sweep)."""
    from biact_drake import evaluation as ev
    from biact_drake.data.collect import CollectionMismatchError, plan_collection
    from biact_drake.data.replay import scene_for_episode
    from biact_drake.station.builders import MakeBilateralStation
    from biact_drake.tasks.disturbances import STAND_JOINT
    from biact_drake.tasks.pick_place import STAND_XY

    out, jobs, _ = collection
    plan = plan_collection("pick_place", ["foam_ball"], 8, tmp_path, stand_spread=0.04, nudge_mm=30)
    offsets = np.array([job.stand_offset for job in plan])
    assert len({tuple(o) for o in offsets}) == 8 and np.linalg.norm(offsets, axis=1).max() <= 0.04
    nudges = [job.nudge_mm for job in plan]
    assert len(set(nudges)) == 8 and 0 <= min(nudges) and max(nudges) <= 30
    again = plan_collection("pick_place", ["foam_ball"], 8, tmp_path, stand_spread=0.04, nudge_mm=30)
    assert [(job.stand_offset, job.nudge_mm) for job in again] == [(job.stand_offset, job.nudge_mm) for job in plan]
    # Each draw is its own: the spread's offsets do not depend on whether a nudge is asked.
    spread_only = plan_collection("pick_place", ["foam_ball"], 8, tmp_path, stand_spread=0.04)
    assert [job.stand_offset for job in spread_only] == [job.stand_offset for job in plan]
    assert all(job.stand_offset == (0.0, 0.0) and job.nudge_mm == 0 for job in jobs)
    with pytest.raises(CollectionMismatchError, match=r"stand_offset is \[0\.0, 0\.0\], this job's"):
        list(collect([dc.replace(plan[0], path=jobs[1].path, seed=jobs[1].seed)], StationConfig(), CAMERAS))
    with pytest.raises(ValueError, match="the drawer task's stand does not move"):
        plan_collection("drawer", ["foam_ball"], 1, tmp_path, stand_spread=0.01)
    with pytest.raises(ValueError, match="the drawer task's operator does not follow a nudge"):
        plan_collection("drawer", ["foam_ball"], 1, tmp_path, nudge_mm=10)
    with pytest.raises(ValueError, match=r"--stand-spread must be in \[0, 0.05\]"):
        plan_collection("pick_place", ["foam_ball"], 1, tmp_path, stand_spread=0.5)
    with pytest.raises(ValueError, match=r"--nudge must be in \[0, 40\] mm"):
        plan_collection("pick_place", ["foam_ball"], 1, tmp_path, nudge_mm=-1)

    # 3-4 cm from the task's place and nudged 20-30 mm.
    far = max(plan, key=lambda job: min(np.linalg.norm(job.stand_offset) / 0.04, job.nudge_mm / 30))
    assert np.linalg.norm(far.stand_offset) > 0.03 and far.nudge_mm > 20
    (summary,) = collect([far], StationConfig(), CameraConfig(height=48, width=64))
    assert all(summary.stages.values()), summary.stages
    episode = read_episode(far.path, images=False)
    assert list(episode.attrs["stand_offset"]) == list(far.stand_offset)
    assert float(episode.attrs["nudge_mm"]) == far.nudge_mm
    station = MakeBilateralStation(StationConfig(), scene=scene_for_episode(episode.attrs))
    plant = station.GetSubsystemByName("plant")
    context = plant.CreateDefaultContext()
    stand = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("stand")).translation()
    np.testing.assert_allclose(stand[:2], STAND_XY + far.stand_offset, atol=1e-9)
    slide = plant.GetJointByName(STAND_JOINT).position_start()
    moved = episode.plant_positions[-1, slide : slide + 2] - episode.plant_positions[0, slide : slide + 2]
    assert np.linalg.norm(moved) == pytest.approx(far.nudge_mm / 1000, abs=1e-3)

    setup = ev.EvalSetup(policy=f"replay:{tmp_path}", task="pick_place")
    (result,) = ev.run_trials(setup, ev.plan_replay(tmp_path, "pick_place"))
    assert result.total, result.stages
