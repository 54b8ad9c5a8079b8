"""The small summary of an evaluation: what ran, on which code, and its success per object and
stage, without the per-trial detail. An evaluation writes it as ``summary.json`` beside its
``results.json``; copied into ``docs/study/data/``, such files are the source of the docs' tables
(:mod:`biact_drake.evaluation.study`)."""

from __future__ import annotations

from pydrake.common.yaml import yaml_load_typed

from biact_drake.autonomy.config import ExecutionConfig
from biact_drake.evaluation.planning import EVAL_SEED_BASE

SUMMARY_JSON = "summary.json"


def summary_record(payload: dict, *, source: str = "measured") -> dict:
    """The small summary of an evaluation's ``results.json`` payload (meta, summary, trials)."""
    meta, summary, trials = payload["meta"], payload["summary"], payload.get("trials", [])
    text = meta.get("execution_config")
    mode = yaml_load_typed(schema=ExecutionConfig, data=text).mode if text else "chunk"
    seeds = sorted({int(trial["seed"]) for trial in trials})
    record = {
        "label": meta.get("label"),
        "policy": meta.get("policy"),
        "task": summary["task"],
        "mode": mode,
        "eval_seed_set": meta.get("seed"),
        "trial_seeds": [seeds[0], seeds[-1]] if seeds else [],
        "trials": summary["trials"],
        "git_revision": meta.get("git_revision"),
        "versions": {key: meta.get(key) for key in ("drake", "torch", "python", "machine")},
        "source": source,
    }
    keep = ("success", "success_by_object", "trials_by_object", "held_steps", "rate_limited_steps")
    keep += ("max_current_ratio", "min_joint_margin_rad", "mean_duration_s", "undone", "stopped_done")
    keep += ("stopped_broken", "wall_seconds", "trials_per_minute", "failed_trials")
    record.update({key: summary[key] for key in keep if key in summary})
    # An evaluation before meta recorded the set (not the oracle's: its seeds are the episodes').
    if record["eval_seed_set"] is None and seeds and seeds[0] >= EVAL_SEED_BASE:
        record["eval_seed_set"] = (seeds[0] - EVAL_SEED_BASE) // 100000
    return record


def percent(rate: float) -> str:
    return f"{100 * rate:.0f}"
