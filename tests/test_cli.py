"""The command line as a user runs it: JSON on stdout, a replay page, the benchmark's keys."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from biact_drake.core.config import NUM_JOINTS

TELEOP_KEYS = {
    "tracking_rms_rad",
    "leader_target_rms_rad",
    "force_sum_mean_nm",
    "true_force_sum_rms_nm",
    "max_current_ratio",
    "sim_seconds",
}


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "biact_drake.cli", *args], capture_output=True, text=True, timeout=300, check=False
    )


def test_teleop_json_is_one_object_on_stdout(tmp_path):
    html = tmp_path / "replay.html"
    result = run_cli("teleop", "--duration", "0.5", "--json", "--html", str(html))
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)  # nothing but the object
    assert TELEOP_KEYS <= summary.keys()
    for key in ("tracking_rms_rad", "leader_target_rms_rad", "force_sum_mean_nm", "true_force_sum_rms_nm"):
        assert len(summary[key]) == NUM_JOINTS
    assert summary["sim_seconds"] == pytest.approx(0.5, abs=0.002)
    page = html.read_text()
    assert page.startswith("<!DOCTYPE html>")
    assert "<script src=" not in page  # self-contained
    from pydrake.geometry import Meshcat

    empty = len(Meshcat().StaticHtml())
    assert len(page) > empty + 50_000  # the scene and its animation are embedded


def test_bad_config_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller:\n  velocity_gain: [40, 40, 40]\n")
    result = run_cli("teleop", "--config", str(bad), "--json")
    assert result.returncode == 2
    assert "velocity_gain needs 5 values" in result.stderr
    assert result.stdout == ""


def test_bench_station_prints_its_figures():
    result = run_cli("bench", "station", "--duration", "0.3", "--json")
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    assert {"plant_step_us", "diagram_step_us", "ratio", "real_time_factor"} <= figures.keys()
    assert figures["ratio"] == pytest.approx(figures["diagram_step_us"] / figures["plant_step_us"])


def test_diagram_draws_both_stations(tmp_path):
    import shutil

    dot = tmp_path / "autonomous.dot"
    assert run_cli("diagram", "--mode", "autonomous", "--out", str(dot)).returncode == 0
    text = dot.read_text()
    for name in ("policy", "command_hold", "controller", "observer", "gripper_camera", "force_filter"):
        assert f"name={name}" in text, name
    if shutil.which("dot"):
        svg = tmp_path / "teleop.svg"
        result = run_cli("diagram", "--mode", "teleop", "--out", str(svg))
        assert result.returncode == 0, result.stderr
        assert svg.read_text().lstrip().startswith("<?xml") and "name=operator" in svg.read_text()


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["teleop", "--duration", "-3"], "--duration"),
        (["train", "--data", ".", "--out", "x", "--steps", "0"], "--steps"),
        (["bench", "autonomous", "--trials", "0"], "--trials"),
        (["drive", "--duration", "0"], "--duration"),
        (["eval", "--policy", "x.pt", "--task", "pick_place", "--stop-after", "soon"], "--stop-after"),
        (["eval", "--policy", "x.pt", "--task", "pick_place", "--stop-after", "-1"], "--stop-after"),
        (["eval", "--policy", "x.pt", "--task", "pick_place", "--ensemble-rate", "-1.5"], "--ensemble-rate"),
        (["eval", "--policy", "x.pt", "--task", "pick_place", "--ensemble-rate", "nan"], "--ensemble-rate"),
        (["eval", "--policy", "x.pt", "--task", "pick_place", "--done-after-motion", "-1"], "--done-after-motion"),
        (["eval", "--policy", "x.pt", "--task", "pick_place", "--object-color", "1,0"], "--object-color"),
        (["run", "--policy", "x.pt", "--object-color", "0.5,0.5,2"], "--object-color"),
        (["eval", "--policy", "x.pt", "--task", "pick_place", "--threads", "0"], "--threads"),
        (["train", "--data", ".", "--out", "x", "--threads", "0"], "--threads"),
        (["validate", "x.pt", "--data", ".", "--stride", "0"], "--stride"),
    ],
)
def test_a_bad_value_is_one_line_naming_the_flag(args, flag, capsys):
    """In-process: the exit status, and one line on stderr naming the flag (no traceback, no usage)."""
    from biact_drake import cli

    try:
        code = cli.main(args)
    except SystemExit as exit:  # argparse's own checks (a choice, a type) exit
        code = exit.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert flag in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize(
    ("args", "flag", "value", "choices"),
    [
        (
            ["eval", "--policy", "x.pt", "--task", "pick_place", "--mode", "fast"],
            "--mode",
            "fast",
            ["chunk", "ensemble"],
        ),
        (["run", "--task", "kitchen"], "--task", "kitchen", ["pick_place", "drawer"]),
        (["teleop", "--scenario", "jump"], "--scenario", "jump", ["free", "contact"]),
        (["bench", "warp"], "bench", "warp", ["station", "record", "autonomous"]),
    ],
)
def test_a_bad_choice_is_one_line_naming_the_flag_the_value_and_the_choices(args, flag, value, choices, capsys):
    from biact_drake import cli

    with pytest.raises(SystemExit) as exit:
        cli.main(args)
    err = capsys.readouterr().err
    assert exit.value.code == 2
    assert len(err.strip().splitlines()) == 1 and "usage:" not in err, err
    assert flag in err and repr(value) in err and all(choice in err for choice in choices), err


def test_stop_after_demonstration_is_the_tasks_longest_demonstration():
    from biact_drake import cli
    from biact_drake.tasks import get_task

    parser = cli.build_parser()
    for task in ("pick_place", "drawer"):
        args = parser.parse_args(["eval", "--policy", "x.pt", "--task", task, "--stop-after", "demonstration"])
        assert cli.common.execution_config(args).stop_after_s == get_task(task).duration_range[1]
    args = parser.parse_args(["eval", "--policy", "x.pt", "--task", "drawer", "--stop-after", "12.5"])
    assert cli.common.execution_config(args).stop_after_s == 12.5
    assert (
        cli.common.execution_config(parser.parse_args(["eval", "--policy", "x.pt", "--task", "drawer"])).stop_after_s
        is None
    )


def test_the_ensemble_rate_reaches_the_execution_config():
    from biact_drake import cli

    parser = cli.build_parser()
    for command in (["eval", "--policy", "x.pt"], ["run", "--object", "canele"]):
        args = parser.parse_args([*command, "--task", "pick_place", "--mode", "ensemble", "--ensemble-rate", "0.1"])
        assert cli.common.execution_config(args).ensemble_rate == 0.1
    assert (
        cli.common.execution_config(parser.parse_args(["eval", "--policy", "x.pt", "--task", "drawer"])).ensemble_rate
        == 0.01
    )


def test_the_object_color_reaches_the_perturbation_and_nothing_else_changes_without_it():
    from biact_drake import cli
    from biact_drake.station.config import PerturbationConfig

    parser = cli.build_parser()
    for command in (["eval", "--policy", "x.pt"], ["run", "--object", "canele"], ["sweep", "--vary", "mass=1"]):
        args = parser.parse_args([*command, "--task", "pick_place", "--object-color", "0.95,0.85,0.2"])
        assert cli.common.perturbation_config(args) == PerturbationConfig(object_color=[0.95, 0.85, 0.2])
    assert cli.common.perturbation_config(
        parser.parse_args(["eval", "--policy", "x.pt", "--task", "drawer"])
    ).is_neutral


def test_collect_plans_random_object_colors_on_request(monkeypatch, tmp_path):
    import biact_drake.data.collect as collect_module
    from biact_drake import cli

    planned = []
    real = collect_module.plan_collection

    def plan_and_stop(*args, **kwargs):
        planned.append(real(*args, **kwargs))
        raise ValueError("planned")  # stop before anything is recorded

    monkeypatch.setattr(collect_module, "plan_collection", plan_and_stop)
    for coloring in ("own", "random"):
        assert cli.main(["collect", "--out", str(tmp_path), "--episodes", "2", "--object-colors", coloring]) == 2
    assert cli.main(["collect", "--out", str(tmp_path), "--episodes", "2", "--stand-spread", "0.03"]) == 2
    assert cli.main(["collect", "--out", str(tmp_path), "--episodes", "2", "--nudge", "20"]) == 2
    own, random, spread, nudged = planned
    assert [job.nudge_mm for job in own] == [0.0, 0.0] and all(0 < job.nudge_mm <= 20 for job in nudged)
    assert [job.object_color for job in own] == [None, None]
    assert all(job.object_color is not None for job in random)
    assert [job.stand_offset for job in own] == [(0.0, 0.0)] * 2 and all(any(job.stand_offset) for job in spread)


def test_the_threads_flag_is_read_on_eval_sweep_and_select(tmp_path):
    from biact_drake import cli

    parser = cli.build_parser()
    replay = ["--policy", f"replay:{tmp_path}", "--task", "pick_place"]
    for command in (
        ["eval", *replay],
        ["sweep", *replay, "--vary", "mass=1"],
        ["select", "x.pt", "--task", "pick_place"],
    ):
        assert cli.common.threads(parser.parse_args([*command, "--threads", "1"])) == 1
        assert cli.common.threads(parser.parse_args(command)) is None


def test_a_policys_default_mode_is_the_one_its_checkpoint_records(tmp_path):
    """The shipped policies record ensemble mode (their evaluated one): run, eval and sweep default
    to it; --mode chunk (the paper's) still chooses chunk; a checkpoint that records none runs chunked."""
    import dataclasses as dc

    from biact_drake import cli
    from biact_drake import evaluation as ev
    from biact_drake.policy.checkpoint import load_checkpoint, save_checkpoint

    parser = cli.build_parser()
    shipped = ev.shipped_policy("pick_place")
    assert cli.common.execution_config(parser.parse_args(["run", "--task", "pick_place"]), shipped).mode == "ensemble"
    for command in (["eval", "--policy", str(shipped)], ["sweep", "--policy", str(shipped), "--vary", "mass=1"]):
        assert cli.common.execution_config(parser.parse_args([*command, "--task", "pick_place"])).mode == "ensemble"
        assert (
            cli.common.execution_config(parser.parse_args([*command, "--task", "pick_place", "--mode", "chunk"])).mode
            == "chunk"
        )
    unrecorded = tmp_path / "unrecorded.pt"
    save_checkpoint(unrecorded, dc.replace(load_checkpoint(shipped), execution=None))
    assert (
        cli.common.execution_config(
            parser.parse_args(["eval", "--policy", str(unrecorded), "--task", "pick_place"])
        ).mode
        == "chunk"
    )
    run_help = " ".join(parser._subparsers._group_actions[0].choices["run"].format_help().split())
    assert "chunk (the paper's" in run_help and "ensemble for the shipped policies" in run_help
