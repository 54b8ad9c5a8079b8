"""Robustness sweeps: success per stage against each value of one factor (``biact-drake sweep``).

The factors are the robustness studies the Bi-ACT paper lists as future work, each changing one
thing only (:class:`biact_drake.config.PerturbationConfig`, and the controller's communication
delay):

    light          every light's intensity, × value
    light_azimuth  the ceiling light turned about the vertical by value degrees
    camera_x/y/z   both cameras moved by value metres (world x/y/z for the overhead camera, the
                   same offset in the wrist frame for the gripper camera)
    object_x/y     the object's start position moved by value metres, with its stand (it rests on
                   the stand's pins as always)
    mass           the object's mass (and inertia) × value
    delay          the communication delay between the policy's command and the controller, ms
    torque_noise   Gaussian noise on the τ̂ the policy reads, N·m standard deviation
    nudge          the object moved with its stand during the approach, mm (seeded direction
                   and moment; biact_drake.tasks.disturbances)
    distractors    that many other objects of the nine resting on the table, away from the stand

Every value runs the same trials (the same seeds) through :func:`biact_drake.evaluate.run_evaluation`
into ``OUT/<factor>_<value>/``; the sweep writes ``sweep.json``, ``sweep.csv``, ``sweep.md`` and
``sweep.png`` (success per stage against the value) in ``OUT``.

A breaking-point sweep (``until_below``) runs the values in the order given, from the mildest out,
and stops after the first whose total success falls below that rate: that value is the factor's
breaking point (``breaking_point`` in ``sweep.json``; None when every value held). On
pick-and-place the total is the place stage (a place needs the move and the pick).
"""

from __future__ import annotations

import csv
import dataclasses as dc
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from biact_drake.core.errors import UserError
from biact_drake.evaluation.planning import TrialJob
from biact_drake.evaluation.reports import summarize_trials
from biact_drake.evaluation.runs import RECORDED_TRIALS, run_evaluation
from biact_drake.evaluation.setup import EvalSetup

FACTORS = {
    "light": "light intensity (× nominal)",
    "light_azimuth": "ceiling light azimuth (deg)",
    "camera_x": "camera offset x (m)",
    "camera_y": "camera offset y (m)",
    "camera_z": "camera offset z (m)",
    "object_x": "object offset x (m)",
    "object_y": "object offset y (m)",
    "mass": "object mass (× nominal)",
    "delay": "communication delay (ms)",
    "torque_noise": "τ̂ noise (N·m std)",
    "nudge": "object and stand nudged during the approach (mm)",
    "distractors": "other objects on the table (count)",
}


# Each factor's value that leaves the station as it is (0 for the offsets, the noise, the delay
# and the counts); a breaking-point figure starts each factor's curve there, at the baseline.
UNSHIFTED = {"light": 1.0, "mass": 1.0}


def unshifted_value(name: str) -> float:
    return UNSHIFTED.get(name, 0.0)


def parse_vary(text: str) -> tuple[str, list[float]]:
    """``NAME=v1,v2,...`` → (name, values)."""
    name, _, values = text.partition("=")
    name = name.strip()
    if name not in FACTORS:
        raise UserError(f"--vary: unknown factor {name!r}; the factors are {', '.join(FACTORS)}")
    try:
        numbers = [float(v) for v in values.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"--vary {name}: values must be numbers, got {values!r}") from None
    if not numbers:
        raise UserError(f"--vary {name}=v1,v2,...: no values given")
    return name, numbers


def apply_factor(setup: EvalSetup, name: str, value: float) -> EvalSetup:
    """``setup`` with one factor set to ``value`` and everything else as it was."""
    perturbation, config = setup.perturbation, setup.config
    if name == "light":
        perturbation = dc.replace(perturbation, light_scale=value)
    elif name == "light_azimuth":
        x, y, z = perturbation.light_direction
        c, s = math.cos(math.radians(value)), math.sin(math.radians(value))
        perturbation = dc.replace(perturbation, light_direction=[c * x - s * y, s * x + c * y, z])
    elif name.startswith("camera_"):
        offset = list(perturbation.camera_offset)
        offset["xyz".index(name[-1])] += value
        perturbation = dc.replace(perturbation, camera_offset=offset)
    elif name.startswith("object_"):
        offset = list(perturbation.object_offset)
        offset["xy".index(name[-1])] += value
        perturbation = dc.replace(perturbation, object_offset=offset)
    elif name == "mass":
        perturbation = dc.replace(perturbation, object_mass_scale=value)
    elif name == "torque_noise":
        perturbation = dc.replace(perturbation, torque_noise=value)
    elif name == "nudge":
        perturbation = dc.replace(perturbation, nudge_mm=value)
    elif name == "distractors":
        if value != int(value):
            raise UserError(f"--vary distractors: counts must be whole numbers, got {value:g}")
        perturbation = dc.replace(perturbation, distractors=int(value))
    elif name == "delay":
        controller = dc.replace(config.controller, communication_delay=value / 1000.0)
        config = dc.replace(config, controller=controller)
    else:  # pragma: no cover - parse_vary checks the names
        raise UserError(f"unknown factor {name!r}")
    perturbation.validate()
    config.validate()
    return dc.replace(setup, perturbation=perturbation, config=config)


def value_dir(out: Path, name: str, value: float) -> Path:
    return Path(out) / f"{name}_{value:g}"


def run_sweep(
    setup: EvalSetup,
    jobs: Sequence[TrialJob],
    name: str,
    values: Sequence[float],
    out: str | Path,
    *,
    workers: int = 1,
    ray: str | None = None,
    resume: bool = False,
    record: bool = False,
    on_result: Callable | None = None,
    until_below: float | None = None,
    seed: int | None = None,
) -> dict:
    """Runs the jobs at every value of the factor; writes the per-value results and the sweep's
    files. With ``record`` every trial is also written as an episode file, under its value's
    directory (``trials/``), to be watched with ``biact-drake replay``. With ``until_below`` the
    sweep stops after the first value whose total success is below it (the breaking point).
    ``seed`` (the evaluation seed set the jobs were planned from) goes into each value's results."""
    if until_below is not None and not 0.0 < until_below <= 1.0:
        raise UserError(f"--until-below must be a success rate in (0, 1], got {until_below:g}")
    out = Path(out)
    rows = []
    # Every value's setup first: a value the factor cannot take stops the sweep before any trial.
    setups = [apply_factor(setup, name, value) for value in values]
    for value, varied in zip(values, setups, strict=True):
        directory = value_dir(out, name, value)
        if record:
            varied = dc.replace(varied, record_dir=directory / RECORDED_TRIALS)
        results, wall = run_evaluation(
            varied, jobs, directory, workers=workers, ray=ray, resume=resume, on_result=on_result
        )
        from biact_drake.evaluation.reports import run_meta, write_results

        summary = summarize_trials(results, wall)
        write_results(directory, results, summary, run_meta(varied, label=f"{name} = {value:g}", seed=seed))
        rows.append({"value": value, "directory": directory.name, **summary})
        if until_below is not None and summary["success"]["total"] < until_below:
            break
    sweep = {"factor": name, "label": FACTORS[name], "policy": setup.policy, "task": setup.task, "values": rows}
    if until_below is not None:
        sweep["until_below"] = until_below
        sweep["values_asked"] = list(values)
        sweep["breaking_point"] = breaking_point(rows, until_below)
    write_sweep(out, sweep)
    return sweep


def breaking_point(rows: Sequence[dict], rate: float) -> float | None:
    """The first value (in the sweep's order) whose total success is below ``rate``; None if none is."""
    return next((row["value"] for row in rows if row["success"]["total"] < rate), None)


def write_sweep(out: Path, sweep: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    stages = list(sweep["values"][0]["success"])
    (out / "sweep.json").write_text(json.dumps(sweep, indent=1) + "\n")
    with (out / "sweep.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow([sweep["factor"], "trials", *stages, "held_steps", "max_current_ratio"])
        for row in sweep["values"]:
            writer.writerow(
                [
                    row["value"],
                    row["trials"],
                    *(f"{row['success'][s]:.3f}" for s in stages),
                    row["held_steps"],
                    f"{row['max_current_ratio']:.3f}",
                ]
            )
    lines = [
        f"**{sweep['label']}**: {sweep['policy']} on {sweep['task']} (success %)",
        "",
        f"| {sweep['factor']} | trials | " + " | ".join(s.capitalize() for s in stages) + " |",
        "|" + "---|" * (len(stages) + 2),
    ]
    for row in sweep["values"]:
        cells = " | ".join(f"{100 * row['success'][s]:.0f}" for s in stages)
        lines.append(f"| {row['value']:g} | {row['trials']} | {cells} |")
    if "until_below" in sweep:
        point = sweep["breaking_point"]
        lines += [
            "",
            f"Breaking point (total success below {100 * sweep['until_below']:g} %): "
            + (f"{point:g}" if point is not None else "none of " + ", ".join(f"{v:g}" for v in sweep["values_asked"])),
        ]
    (out / "sweep.md").write_text("\n".join(lines) + "\n")
    sweep_figure(sweep).savefig(out / "sweep.png", dpi=100)


def sweep_figure(sweep: dict):
    from matplotlib.figure import Figure

    stages = list(sweep["values"][0]["success"])
    values = np.array([row["value"] for row in sweep["values"]])
    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.add_subplot()
    for stage in stages:
        ax.plot(values, [100 * row["success"][stage] for row in sweep["values"]], "o-", label=stage.capitalize())
    ax.set_xlabel(sweep["label"])
    ax.set_ylabel("success (%)")
    ax.set_ylim(-5, 105)
    ax.set_title(f"{sweep['task']}: success against {sweep['factor']}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return fig
