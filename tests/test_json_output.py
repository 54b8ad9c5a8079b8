"""``--json`` prints exactly one JSON object on stdout, wherever it is offered: every command that
has the flag is run here (cheaply) or named with the test that runs and parses it."""

from __future__ import annotations

import argparse
import json

import pytest

from biact_drake import cli

# Commands whose --json another test runs and parses (they need minutes or a Ray cluster).
ELSEWHERE = {
    "bench ray": "tests/test_cluster.py::test_bench_ray_prints_one_json_object",
    "reproduce": "tests/test_reproduce.py::test_a_tiny_reproduction_runs_every_stage_and_resumes",
    "validate": "tests/test_policy_train.py::test_cli_validate",  # needs a run that held episodes out
    "export-lerobot": "tests/test_lerobot.py::exported",
    # The real arms' commands run against the emulator (hw emulate: JSON lines, its ports then its report).
    "hw check": "tests/test_hardware.py::test_check_reports_the_servos",
    "hw calibrate": "tests/test_hardware.py::test_calibrate_finds_the_mounting",
    "hw teleop": "tests/test_hardware.py::test_lockstep_contact_teleop_matches_the_simulation",
    "hw run": "tests/test_hardware.py::test_hw_run_with_a_tiny_policy_holds_no_unsafe_step",
    "hw emulate": "tests/test_hardware.py::Emulator",
    "bench hw": "tests/test_hardware.py::test_bench_hw_prints_its_figures",
}


def commands_with_json() -> set[str]:
    """Every command (``bench`` ones as ``bench NAME``) whose parser has a ``--json`` flag."""
    found = set()

    def visit(parser: argparse.ArgumentParser, prefix: str):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    visit(sub, f"{prefix} {name}".strip())
            elif "--json" in action.option_strings:
                found.add(prefix)

    visit(cli.build_parser(), "")
    return found


@pytest.fixture(scope="module")
def runs(pick_place_collection, tiny_checkpoint, tmp_path_factory):
    """The arguments of a cheap run of each command, on the shared episodes and tiny policy."""
    directory, jobs, _ = pick_place_collection
    episode = str(jobs[0].path)
    out = tmp_path_factory.mktemp("json")
    replay = ["--policy", f"replay:{directory}", "--task", "pick_place", "--objects", "softball", "--trials", "1"]
    tiny = ["--policy", str(tiny_checkpoint), "--task", "pick_place", "--objects", "softball", "--trials", "1"]
    return {
        "teleop": ["teleop", "--duration", "0.2"],
        "record": ["record", "--duration", "0.05", "--image-size", "32x48", "--out", str(out / "take.hdf5")],
        # The shared collection's own plan: both episodes are kept, none recorded again.
        "collect": ["collect", "--out", str(directory), "--objects", "softball,foam_ball", "--episodes", "2"]
        + ["--camera-size", "96x128"],
        "replay": ["replay", episode],
        "probe": ["probe", episode, "--policy", str(tiny_checkpoint), "--every", "4"],
        "eval": ["eval", *replay, "--out", str(out / "a")],
        "run": [
            "run",
            "--policy",
            str(tiny_checkpoint),
            "--task",
            "pick_place",
            "--object",
            "softball",
            "--time-cap",
            "0.3",
        ],
        "sweep": ["sweep", *replay, "--vary", "mass=1", "--out", str(out / "sweep")],
        "select": ["select", str(tiny_checkpoint), *tiny[2:], "--time-cap", "0.3", "--out", str(out / "select")],
        "bench station": ["bench", "station", "--duration", "0.05"],
        "bench record": ["bench", "record", "--duration", "0.02", "--workers", "0"],
        "bench policy": ["bench", "policy", "--config", "cpu", "--threads", "1", "--budget", "0.2"],
        "bench autonomous": ["bench", "autonomous", "--policy", str(tiny_checkpoint), "--duration", "0.05"]
        + ["--trials", "1", "--workers", "1", "--time-cap", "0.3"],
    }


def test_every_command_with_json_is_checked(runs):
    assert commands_with_json() == set(runs) | set(ELSEWHERE)


CHEAP = ["teleop", "record", "collect", "replay", "probe", "eval", "run", "sweep", "select"]
CHEAP += ["bench station", "bench record", "bench policy", "bench autonomous"]


def test_every_cheap_run_is_listed(runs):
    assert set(CHEAP) == set(runs)


@pytest.mark.parametrize("name", CHEAP)
def test_each_json_is_one_object_and_nothing_else_on_stdout(name, runs, capsys):
    assert cli.main([*runs[name], "--json"]) == 0, name
    out = json.loads(capsys.readouterr().out)  # one object; anything else fails to parse
    assert isinstance(out, dict), name
    if name == "collect":
        assert out["new_episodes"] == 0
    if name == "bench autonomous":  # its trials end at the cap it was given
        assert out["trial_seconds"] == 0.3
        # The query's mean is over the timed 0.05 s alone (5 queries at 100 Hz), not the warm-up's.
        assert out["ensemble_queries_timed"] == {"torch": 5, "onnx": 5}
    if name == "eval":  # eval --compare, with two evaluations to compare (this one, and itself)
        first = runs["eval"][runs["eval"].index("--out") + 1]
        assert cli.main(["eval", "--compare", first, first, "--json"]) == 0
        compared = json.loads(capsys.readouterr().out)
        assert compared["success"]["total"] == [1.0, 1.0] and compared["task"] == "pick_place"
