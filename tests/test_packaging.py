"""models/ ships inside a non-editable wheel, and the installed package finds it from anywhere."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_wheel_ships_the_models_and_they_load_from_another_directory(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("biact_drake-*.whl")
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

    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    probe = (
        "import biact_drake.resources as r\n"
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
