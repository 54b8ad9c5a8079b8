"""LeRobot datasets both ways: an export that LeRobot's own layout rules and an independent
validator (lerobot-doctor) accept, a round trip that keeps every number and every frame within the
codec's error, training from the export as from the episode files, and one line per bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from biact_drake import cli
from biact_drake.core.config import CAMERA_NAMES
from biact_drake.data.episodes import read_episode
from biact_drake.data.lerobot import export_lerobot, video_key
from biact_drake.data.lerobot_import import import_lerobot

# lerobot-doctor's warnings an export of the shared recordings gets, each explained.
EXPLAINED_WARNINGS = {
    # τ̂ of the elbow and the gripper spike for a few samples where the grip and the set-down land
    # (contact transients the force channel carries): more than 10 std from the mean.
    "Data Distribution": "extreme outlier",
}


@pytest.fixture(scope="module")
def exported(pick_place_collection, tmp_path_factory):
    """The shared recordings exported by the command a user runs, its ``--json`` summary parsed."""
    import contextlib
    import io

    from biact_drake import cli

    directory, jobs, _ = pick_place_collection
    out = tmp_path_factory.mktemp("lerobot") / "dataset"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = cli.main(["export-lerobot", str(directory), str(out), "--repo-id", "lab/biact_pick_place", "--json"])
    assert code == 0
    summary = json.loads(stdout.getvalue())  # one object, nothing else on stdout
    return out, jobs, summary


@pytest.mark.slow
def test_the_export_has_lerobots_layout_and_features(exported):
    out, jobs, summary = exported
    for part in ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet"):
        assert (out / part).is_file(), part
    assert (out / "data/chunk-000/file-000.parquet").is_file()
    for camera in CAMERA_NAMES:
        assert (out / f"videos/{video_key(camera)}/chunk-000/file-000.mp4").is_file()
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 100 and info["total_episodes"] == 2
    features = info["features"]
    assert features["observation.state"]["shape"] == [15] and features["observation.state"]["names"][10] == "tau_waist"
    assert features["action"]["names"] == features["observation.state"]["names"]
    assert {"leader.state", "follower.contact_torque", "timestamp", "frame_index", "episode_index", "index"} <= set(
        features
    )
    assert features["observation.images.gripper"]["info"]["video.codec"] == "h264"
    assert summary["tasks"] == [
        "pick the softball and place it in the circle",
        "pick the foam ball and place it in the circle",
    ]
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["biact_drake/object"] for e in episodes] == ["softball", "foam_ball"]
    assert all(e["biact_drake/success_place"] for e in episodes)
    assert [e["biact_drake/seed"] for e in episodes] == [job.seed for job in jobs]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert np.array(stats["observation.images.overhead"]["mean"]).shape == (3, 1, 1)


def test_lerobot_doctor_finds_no_failing_check(exported):
    from lerobot_doctor.dataset_loader import load_dataset
    from lerobot_doctor.runner import run_checks

    out, _, _ = exported
    report = run_checks(load_dataset(str(out)))
    assert report.summary_counts["FAIL"] == 0, report.summary_counts
    for check in report.results:
        if check.severity.value == "WARN":
            assert check.name in EXPLAINED_WARNINGS, (check.name, [m.message for m in check.messages])
            assert any(EXPLAINED_WARNINGS[check.name] in m.message for m in check.messages)


def test_the_round_trip_keeps_every_number_and_every_frame(exported, tmp_path):
    out, jobs, _ = exported
    data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
    back = import_lerobot(out, tmp_path / "back")
    start = 0
    for job, path in zip(jobs, back, strict=True):
        original, imported = read_episode(job.path), read_episode(path)
        n = len(original)
        rows = slice(start, start + n)
        for column, values in (
            ("observation.state", original.follower),
            ("action", original.action),
            ("leader.state", original.leader),
            ("follower.contact_torque", original.contact_torque),
        ):
            np.testing.assert_array_equal(np.array(data[column][rows]), values.astype(np.float32), err_msg=column)
        # Timestamps step by exactly 10 ms (as float32, from 0 in every episode).
        np.testing.assert_array_equal(
            np.array(data["timestamp"][rows], np.float32), (np.arange(n) / 100).astype(np.float32)
        )
        assert data["frame_index"][rows] == list(range(n)) and data["index"][rows] == list(range(start, start + n))
        np.testing.assert_allclose(imported.follower, original.follower, rtol=1e-6, atol=1e-7)
        assert imported.attrs["object"] == original.attrs["object"] and imported.attrs["seed"] == original.attrs["seed"]
        for camera in CAMERA_NAMES:
            error = (imported.images[camera].astype(float) - original.images[camera].astype(float)) ** 2
            psnr = 10 * np.log10(255**2 / np.maximum(error.mean(axis=(1, 2, 3)), 1e-12))
            assert psnr.min() >= 35.0, (camera, psnr.min())
        start += n


def test_training_from_the_export_sees_the_episode_files_batches(exported, pick_place_collection, tmp_path):
    from policy_support import tiny_config

    from biact_drake.policy.dataset import EpisodeDataset
    from biact_drake.policy.train import episode_directory, train

    out, jobs, _ = exported
    config = tiny_config(image_height=96, image_width=128, steps=2, val_every=2, chunk_size=10)
    imported = episode_directory(f"lerobot:{out}", log=lambda _: None)
    originals = EpisodeDataset([job.path for job in jobs], config)
    copies = EpisodeDataset(sorted(imported.glob("*.hdf5")), config)
    assert len(originals) == len(copies)
    for index in (0, 500, 1200):
        a, b = originals[index], copies[index]
        np.testing.assert_allclose(b["state"], a["state"], atol=1e-4)
        np.testing.assert_allclose(b["actions"], a["actions"], atol=1e-4)
        error = ((b["images"].float() - a["images"].float()) ** 2).mean().item()
        assert 10 * np.log10(255**2 / max(error, 1e-12)) >= 35.0
    result = train(f"lerobot:{out}", config, tmp_path / "run", progress=False, log=lambda _: None, loader_workers=0)
    assert result.step == 2


def test_a_dataset_without_torque_trains_only_the_w_o_force_variant(exported, tmp_path):
    import pyarrow as pa
    from policy_support import tiny_config

    from biact_drake.policy.checkpoint import load_checkpoint
    from biact_drake.policy.train import train

    out, _, _ = exported
    bare = tmp_path / "no_torque"
    shutil.copytree(out, bare)
    info = json.loads((bare / "meta/info.json").read_text())
    path = bare / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    for name in ("observation.state", "action"):  # a position-only robot's dataset: [θ, ω]
        info["features"][name]["shape"], info["features"][name]["names"] = [10], info["features"][name]["names"][:10]
        column = [row[:10] for row in table.column(name).to_pylist()]
        table = table.set_column(table.column_names.index(name), name, pa.array(column, pa.list_(pa.float32(), 10)))
    pq.write_table(table, path)
    (bare / "meta/info.json").write_text(json.dumps(info))
    notes = []
    config = tiny_config(image_height=96, image_width=128, steps=1, val_every=1, chunk_size=10)
    train(bare, config, tmp_path / "run", progress=False, log=notes.append, loader_workers=0)
    assert any("carry no torque" in note and "w/o-force" in note for note in notes)
    assert load_checkpoint(tmp_path / "run" / "last.pt").config.use_force is False


def test_bad_inputs_are_one_line_each_and_leave_no_half_dataset(pick_place_collection, exported, tmp_path, capsys):
    directory, jobs, _ = pick_place_collection
    empty = tmp_path / "empty"
    empty.mkdir()
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    shutil.copy(jobs[0].path, mixed / jobs[0].path.name)
    from biact_drake.data.episodes import write_episode
    from biact_drake.data.recorder import record_teleop
    from biact_drake.station.config import CameraConfig

    write_episode(
        mixed / "episode_teleop.hdf5", record_teleop("free", cameras=CameraConfig(height=96, width=128), duration=0.1)
    )
    foreign = tmp_path / "foreign"
    shutil.copytree(exported[0], foreign)
    pq.write_table(pq.read_table(foreign / "meta/tasks.parquet"), foreign / "data/chunk-000/file-000.parquet")
    cases = [
        (["export-lerobot", str(empty), str(tmp_path / "a")], "no episode files"),
        (["export-lerobot", str(mixed), str(tmp_path / "b")], "mix task"),
        (["export-lerobot", str(directory), str(exported[0])], "exists"),
        (["train", "--data", f"lerobot:{foreign}", "--out", str(tmp_path / "run")], "lacks the columns"),
    ]
    for args, says in cases:
        assert cli.main(args) == 2, args
        err = capsys.readouterr().err.strip()
        assert says in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()

    def killed(name):
        raise KeyboardInterrupt  # Ctrl-C after the first episode

    with pytest.raises(KeyboardInterrupt):
        export_lerobot(directory, tmp_path / "c", progress=killed)
    assert not (tmp_path / "c").exists() and not list(tmp_path.glob(".c.partial"))


def test_the_export_imports_neither_torch_nor_torchvision(pick_place_collection, tmp_path):
    _, jobs, _ = pick_place_collection
    directory = tmp_path / "one"  # one episode is enough to walk the whole path
    directory.mkdir()
    shutil.copy(jobs[1].path, directory / jobs[1].path.name)
    probe = (
        "import sys\n"
        "from biact_drake.data.lerobot import export_lerobot\n"
        f"export_lerobot({str(directory)!r}, {str(tmp_path / 'd')!r}, codec='av1')\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'torchvision')))\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert result.stdout.strip().splitlines()[-1] == "[]"
    info = json.loads((tmp_path / "d" / "meta/info.json").read_text())
    assert info["features"]["observation.images.gripper"]["info"]["video.codec"] == "av1"
