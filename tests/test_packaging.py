"""models/ ships inside a non-editable wheel, and the installed package finds it from anywhere."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path]:
    """The project built as a non-editable wheel and installed into a folder of its own: (wheel, site)."""
    folder = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(folder), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (wheel,) = folder.glob("biact_drake-*.whl")
    target = folder / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
    )
    return wheel, target


def test_wheel_ships_the_models_and_they_load_from_another_directory(installed, tmp_path):
    wheel, target = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for model in (
        "package.xml",
        "omx_arm.sdf",
        "table.sdf",
        "obstacle.sdf",
        "pick_stand.sdf",
        "place_circle.sdf",
        "drawer.sdf",
    ):
        assert f"biact_drake/models/{model}" in names, model
    for part in (
        "policy/act.py",
        "tasks/pick_place.py",
        "tasks/drawer.py",
        "configs/policy_cpu.yaml",
        "configs/policy_paper.yaml",
    ):
        assert f"biact_drake/{part}" in names, part

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    probe = (
        "import biact_drake.core.resources as r\n"
        "from pydrake.multibody.parsing import Parser\n"
        "from pydrake.multibody.plant import MultibodyPlant\n"
        "plant = MultibodyPlant(0.0)\n"
        "parser = Parser(plant)\n"
        "r.add_models_package(parser.package_map())\n"
        "parser.AddModels(url=r.model_url('omx_arm.sdf'))\n"
        "print(r.models_dir())\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=elsewhere,
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        check=True,
    )
    assert Path(result.stdout.strip()) == target / "biact_drake" / "models"


SHIPPED = sorted((ROOT / "models" / "policies").glob("*.pt"))
SHIPPED_PAIRS = (
    ("pick_place", "bi_act"), ("pick_place", "no_force"), ("drawer", "bi_act"),
    ("grip_by_feel", "bi_act"), ("grip_by_feel", "no_force"),
)  # fmt: skip


def test_the_shipped_policies_load_from_the_wheel_and_the_readmes_main_job_runs(installed, tmp_path):
    """Each shipped checkpoint loads with ActPolicy.load from an installed wheel and records its
    evaluated mode; the README's first command (its `biact-drake run`) works there. Whether they
    still do their jobs: tests/test_shipped_policies.py."""
    wheel, target = installed
    assert {p.name for p in SHIPPED} == {f"{task}_{variant}.pt" for task, variant in SHIPPED_PAIRS}
    for path in SHIPPED:
        assert path.stat().st_size <= 20e6, path
    names = set(zipfile.ZipFile(wheel).namelist())
    assert all(f"biact_drake/models/policies/{p.name}" in names for p in SHIPPED)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1", "HOME": str(tmp_path)}
    probe = (
        "import json\n"
        "from biact_drake import evaluation as ev\n"
        "from biact_drake.policy.inference import ActPolicy\n"
        f"for task, variant in {SHIPPED_PAIRS!r}:\n"
        "    path = ev.shipped_policy(task, variant)\n"
        "    policy = ActPolicy.load(path, backend='torch')  # loading is checked here, ONNX elsewhere\n"
        "    assert policy.config.use_force == (variant == 'bi_act'), path\n"
        "    print(json.dumps({'path': str(path), 'mode': policy.evaluated_mode}))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], cwd=elsewhere, env=env, capture_output=True, text=True, check=False, timeout=600
    )
    assert result.returncode == 0, result.stderr[-2000:]
    lines = [json.loads(line) for line in result.stdout.splitlines() if line.startswith("{")]
    assert len(lines) == len(SHIPPED_PAIRS) and all(line["mode"] == "ensemble" for line in lines), lines
    assert all(str(target) in line["path"] for line in lines)

    # The README's main job, as written there (its `biact-drake run ...` part), from the wheel.
    readme = (ROOT / "README.md").read_text()
    command = readme.split("```bash\n", 1)[1].split("\n", 1)[0].split("&& .venv/bin/")[-1].split()
    assert command[0] == "biact-drake" and command[1] == "run", command
    # Cut to 3 s of the trial: what is checked is that the command runs, shows and reports.
    run = subprocess.run(
        [sys.executable, "-m", "biact_drake.cli", *command[1:], "--time-cap", "3"],
        cwd=elsewhere,
        env=env,
        capture_output=True,
        text=True,
        check=False,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    shown = command[command.index("--object") + 1]
    assert "Meshcat: http" in run.stdout and shown in run.stdout and "pick" in run.stdout
