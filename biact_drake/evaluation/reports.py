"""Reports in the paper's layout: success per object and stage, their tables, plots and
side-by-side comparisons, and an evaluation's provenance (``run_meta``)."""

from __future__ import annotations

import csv
import dataclasses as dc
import json
import multiprocessing
import platform
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from biact_drake.evaluation.planning import EvaluationError
from biact_drake.evaluation.setup import EvalSetup
from biact_drake.evaluation.trial import TrialResult
from biact_drake.policy.backends import resolve
from biact_drake.tasks import get_task

RESULTS_JSON, RESULTS_MD, RESULTS_CSV, RESULTS_PNG = "results.json", "results.md", "results.csv", "results.png"
TOTAL = "total"


def summarize_trials(results: Sequence[TrialResult], wall_seconds: float | None = None) -> dict:
    """The shape of ``collect``'s summary: trials, success per stage (and ``total``), per object,
    plus the safety figures (held steps, peak current ratio, smallest joint margin)."""
    results = sorted(results, key=lambda r: r.index)
    failed = [r for r in results if r.error is not None]
    results = [r for r in results if r.error is None]
    if not results:
        raise EvaluationError(f"no trial ran ({len(failed)} failed: {failed[0].error if failed else ''})")
    stages = list(get_task(results[0].task).stages) + [TOTAL]

    def rates(group):
        return {
            stage: float(np.mean([r.total if stage == TOTAL else r.stages[stage] for r in group])) for stage in stages
        }

    objects = list(dict.fromkeys(r.object_name for r in results))
    summary = {
        "task": results[0].task,
        "trials": len(results),
        "success": rates(results),
        "success_by_object": {name: rates([r for r in results if r.object_name == name]) for name in objects},
        "trials_by_object": {name: sum(r.object_name == name for r in results) for name in objects},
        "held_steps": int(sum(r.held_steps for r in results)),
        "rate_limited_steps": int(sum(r.rate_limited_steps for r in results)),
        "stopped_broken": [
            {"index": r.index, "object": r.object_name, "seed": r.seed, "reason": r.stop_reason}
            for r in results
            if r.stop_reason is not None
        ],
        "mean_held_steps": float(np.mean([r.held_steps for r in results])),
        "max_current_ratio": float(max(r.max_current_ratio for r in results)),
        "min_joint_margin_rad": float(min(r.min_joint_margin_rad for r in results)),
        "mean_duration_s": float(np.mean([r.duration_s for r in results])),
        "undone": _undone(results, objects),
        "stopped_done": _stopped_done(results),
        "trial_wall_seconds": float(sum(r.wall_seconds for r in results)),
        "failed_trials": [
            {"index": r.index, "object": r.object_name, "seed": r.seed, "error": r.error} for r in failed
        ],
    }
    tracking = [r.tracking_rms_rad for r in results if r.tracking_rms_rad is not None]
    if tracking:
        summary["tracking_rms_rad"] = {
            "mean": np.mean(tracking, axis=0).tolist(),
            "max": np.max(tracking, axis=0).tolist(),
        }
    if wall_seconds is not None:
        summary["wall_seconds"] = wall_seconds
        summary["trials_per_minute"] = 60.0 * len(results) / wall_seconds if wall_seconds > 0 else None
    return summary


def _undone(results: Sequence[TrialResult], objects: list[str]) -> dict | None:
    """Trials that were a success at some check and not at the end, in all and per object; None
    where trials of an older version (no first_success_s, even on a success) are among them."""
    if any(r.total and r.first_success_s is None for r in results):
        return None
    undone = [r for r in results if r.first_success_s is not None and not r.total]
    return {
        "trials": len(undone),
        "by_object": {name: sum(r.object_name == name for r in undone) for name in objects},
        "mean_first_success_s": float(np.mean([r.first_success_s for r in undone])) if undone else None,
    }


def _stopped_done(results: Sequence[TrialResult]) -> dict | None:
    """Trials in which the policy declared the task done and stopped itself; None where none did."""
    done = [r for r in results if r.done_s is not None]
    if not done:
        return None
    return {
        "trials": len(done),
        "successes": sum(r.total for r in done),
        "mean_done_s": float(np.mean([r.done_s for r in done])),
    }


def write_results(out: str | Path, results: Sequence[TrialResult], summary: dict, meta: dict) -> dict[str, Path]:
    """results.json (per trial and summary), results.md and results.csv (the paper's layout),
    results.png, and summary.json (the small summary docs cite, :mod:`biact_drake.evaluation.summary`)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = sorted(results, key=lambda r: r.index)
    paths = {
        "json": out / RESULTS_JSON,
        "md": out / RESULTS_MD,
        "csv": out / RESULTS_CSV,
        "png": out / RESULTS_PNG,
    }
    payload = {"meta": meta, "summary": summary, "trials": [dc.asdict(r) for r in results]}
    paths["json"].write_text(json.dumps(payload, indent=1) + "\n")
    stages = list(summary["success"])
    title = meta.get("label") or meta.get("policy", "")
    paths["md"].write_text(results_table(summary, title=title) + "\n")
    with paths["csv"].open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["object", "trials", *stages])
        for name, rates in summary["success_by_object"].items():
            writer.writerow([name, summary["trials_by_object"][name], *(f"{rates[s]:.3f}" for s in stages)])
        writer.writerow(["all", summary["trials"], *(f"{summary['success'][s]:.3f}" for s in stages)])
    results_figure(summary, title=title).savefig(paths["png"], dpi=100)
    from biact_drake.evaluation.summary import SUMMARY_JSON, summary_record

    paths["summary"] = out / SUMMARY_JSON
    paths["summary"].write_text(json.dumps(summary_record(payload), indent=1) + "\n")
    return paths


def _percent(rate: float) -> str:
    return f"{100 * rate:.0f}"


def results_table(summary: dict, title: str = "") -> str:
    """The paper's table: success (%) per object and stage, Total last."""
    stages = list(summary["success"])
    header = "| object | trials | " + " | ".join(s.capitalize() for s in stages) + " |"
    lines = [f"**{title}**", ""] if title else []
    lines += [header, "|" + "---|" * (len(stages) + 2)]
    for name, rates in summary["success_by_object"].items():
        cells = " | ".join(_percent(rates[s]) for s in stages)
        lines.append(f"| {name} | {summary['trials_by_object'][name]} | {cells} |")
    lines.append(
        f"| **all** | {summary['trials']} | " + " | ".join(_percent(summary["success"][s]) for s in stages) + " |"
    )
    undone = summary.get("undone")
    if undone and undone["trials"]:
        where = ", ".join(f"{name} {n}" for name, n in undone["by_object"].items() if n)
        lines += [
            "",
            f"{undone['trials']} trial(s) succeeded at some moment (at {undone['mean_first_success_s']:.1f} s "
            f"on the mean) and were undone by the policy before the time cap: {where}.",
        ]
    done = summary.get("stopped_done")
    if done:
        lines += [
            "",
            f"The policy declared the task done and stopped itself in {done['trials']} trial(s) (at "
            f"{done['mean_done_s']:.1f} s on the mean), {done['successes']} of them successes.",
        ]
    return "\n".join(lines)


def results_figure(summary: dict, title: str = ""):
    """Bar plot of success per object and stage."""
    from matplotlib.figure import Figure

    stages = list(summary["success"])
    objects = list(summary["success_by_object"])
    fig = Figure(figsize=(max(6, 1.1 * len(objects) + 2), 4), layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / len(stages)
    x = np.arange(len(objects))
    for k, stage in enumerate(stages):
        values = [100 * summary["success_by_object"][name][stage] for name in objects]
        ax.bar(x + (k - (len(stages) - 1) / 2) * width, values, width, label=stage.capitalize())
    ax.set_xticks(x, [name.replace("_", "\n") for name in objects])
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.set_title(title or "success per object and stage")
    ax.legend(ncols=len(stages), fontsize="small", loc="lower left")
    ax.grid(True, axis="y", alpha=0.3)
    return fig


def load_results(directory: str | Path) -> dict:
    path = Path(directory) / RESULTS_JSON
    if not path.is_file():
        raise EvaluationError(f"no {RESULTS_JSON} in {directory}: run biact-drake eval --out {directory} first")
    return json.loads(path.read_text())


def compare_results(directories: Sequence[str | Path]) -> dict:
    """Evaluations side by side (e.g. Bi-ACT vs w/o force): per object and stage, each
    evaluation's success rate (None where it ran no trial of that object), in the order given."""
    loaded = [load_results(d) for d in directories]
    tasks = {r["summary"]["task"] for r in loaded}
    if len(tasks) != 1:
        raise EvaluationError(f"the results are of different tasks {sorted(tasks)}")
    labels = [r["meta"].get("label") or Path(d).name for r, d in zip(loaded, directories, strict=True)]
    stages = list(loaded[0]["summary"]["success"])
    objects = list(dict.fromkeys(name for r in loaded for name in r["summary"]["success_by_object"]))
    return {
        "task": tasks.pop(),
        "labels": labels,
        "directories": [str(d) for d in directories],
        "stages": stages,
        "success_by_object": {
            name: {s: [r["summary"]["success_by_object"].get(name, {}).get(s) for r in loaded] for s in stages}
            for name in objects
        },
        "success": {s: [r["summary"]["success"][s] for r in loaded] for s in stages},
    }


def compare_table(directories: Sequence[str | Path]) -> str:
    """:func:`compare_results` as a table, each cell "A / B" in %."""
    compared = compare_results(directories)
    stages = compared["stages"]
    lines = [
        f"success (%), {' / '.join(compared['labels'])}",
        "",
        "| object | " + " | ".join(s.capitalize() for s in stages) + " |",
        "|" + "---|" * (len(stages) + 1),
    ]

    def cell(rates):
        return " / ".join("–" if rate is None else _percent(rate) for rate in rates)

    for name, by_stage in compared["success_by_object"].items():
        lines.append(f"| {name} | " + " | ".join(cell(by_stage[s]) for s in stages) + " |")
    lines.append("| **all** | " + " | ".join(cell(compared["success"][s]) for s in stages) + " |")
    return "\n".join(lines)


def run_meta(setup: EvalSetup, *, label: str | None = None, seed: int | None = None) -> dict:
    """Provenance of an evaluation: what ran, how, on which code and machine."""
    from importlib.metadata import PackageNotFoundError, version

    from biact_drake.policy.checkpoint import git_revision

    try:
        drake = version("drake")  # the wheel's version (pydrake itself has no __version__)
    except PackageNotFoundError:  # a source build of Drake
        drake = "unknown"

    meta = {
        "policy": setup.policy,
        "task": setup.task,
        "label": label,
        "seed": seed,
        "execution_config": yaml_dump_typed(setup.execution),
        "perturbation": yaml_dump_typed(setup.perturbation),
        "communication_delay_s": setup.config.controller.communication_delay,
        "backend": None if setup.is_replay else resolve(setup.backend),
        "git_revision": git_revision(),
        "drake": drake,
        "python": platform.python_version(),
        "machine": f"{platform.machine()}, {multiprocessing.cpu_count()} cores",
    }
    try:
        import torch

        meta["torch"] = torch.__version__
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    return meta
