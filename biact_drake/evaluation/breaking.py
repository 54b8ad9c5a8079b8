"""The breaking points of several variants: each variant's ``sweep --until-below`` runs gathered
into one file (``python -m biact_drake.evaluation.study --breaking``), its table (the ``breaking``
kind) and its figure's points (``--plot-shifts``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from biact_drake.evaluation.summary import percent, summary_record
from biact_drake.evaluation.sweep import unshifted_value


def _same_policy(a: str, b: str) -> bool:
    """Whether two policy paths name one file: equal, or one is the other's tail (a committed file
    names the policy relative to the checkout, a sweep's directory names it absolutely)."""
    a_parts, b_parts = Path(a).parts, Path(b).parts
    n = min(len(a_parts), len(b_parts))
    return a_parts[-n:] == b_parts[-n:]


def breaking_record(
    sweeps: dict[str, Sequence[str | Path]],
    note: str,
    kept: dict | None = None,
    baselines: dict[str, dict] | None = None,
) -> dict:
    """The breaking-points file of several variants' sweeps: ``sweeps`` maps each variant's label to
    its ``sweep --until-below`` directories, one per factor (and direction), the same factors in the
    same order for every variant. Per sweep: the factor, the values asked, the points run (success
    per stage and object), the breaking point, and its first value's seeds and code revision (a
    resumed sweep's values may have run on later commits: each value's results.json has its own).

    ``kept``, an earlier breaking-points file of the same variants and policies (say the committed
    one, its sweeps' directories gone with the machine that ran them), goes first: its sweeps stay
    as they are, except those gathered again here, which the new directories replace.

    ``baselines`` maps a variant's label to its unshifted run on the same trials (a results.json or
    its summary file): kept as the variant's ``baseline`` (trials and success), where each factor's
    curve starts in the figure (a kept file's baselines carry over)."""
    variants, thresholds = {}, set()
    if kept is not None:
        thresholds.add(kept["threshold"])
        if set(kept["variants"]) != set(sweeps):
            raise ValueError(f"the kept file's variants {sorted(kept['variants'])} are not these: {sorted(sweeps)}")
    for label, directories in sweeps.items():
        policy, rows = None, []
        if kept is not None:
            policy = kept["variants"][label]["policy"]
            rows = list(kept["variants"][label]["sweeps"])
        for directory in map(Path, directories):
            sweep = json.loads((directory / "sweep.json").read_text())
            if "until_below" not in sweep:
                raise ValueError(f"{directory}: not a breaking-point sweep (run it with --until-below)")
            thresholds.add(sweep["until_below"])
            policy = policy or sweep["policy"]
            if not _same_policy(sweep["policy"], policy):
                raise ValueError(f"{directory}: policy {sweep['policy']}, but {label}'s others ran {policy}")
            # Each value's results lie in its own directory (sweep.value_dir), named in the row.
            first = summary_record(
                json.loads((directory / sweep["values"][0]["directory"] / "results.json").read_text())
            )
            points = [
                {key: row[key] for key in ("value", "trials", "success", "success_by_object")}
                for row in sweep["values"]
            ]
            rows = [row for row in rows if row["sweep"] != directory.name]
            rows.append(
                {
                    "sweep": directory.name,  # e.g. light_down and light_up: one factor, two directions
                    "factor": sweep["factor"],
                    "label": sweep["label"],
                    "values_asked": sweep["values_asked"],
                    "breaking_point": sweep["breaking_point"],
                    "objects": list(first["trials_by_object"]),
                    **{key: first[key] for key in ("task", "mode", "eval_seed_set", "trial_seeds", "git_revision")},
                    "points": points,
                }
            )
        variants[label] = {"policy": policy, "sweeps": rows}
        baseline = (baselines or {}).get(label)
        if baseline is not None:
            if not _same_policy(baseline["policy"], policy):
                raise ValueError(f"{label}'s baseline ran {baseline['policy']}, its sweeps {policy}")
            variants[label]["baseline"] = {key: baseline[key] for key in ("trials", "success", "eval_seed_set")}
        elif kept is not None and "baseline" in kept["variants"][label]:
            variants[label]["baseline"] = kept["variants"][label]["baseline"]
    if len(thresholds) != 1:
        raise ValueError(f"the sweeps stop at different rates ({sorted(thresholds)}): one threshold per file")
    asked = {label: [(row["factor"], row["values_asked"]) for row in v["sweeps"]] for label, v in variants.items()}
    if len({json.dumps(a) for a in asked.values()}) != 1:
        raise ValueError(f"the variants must sweep the same factors and values in the same order: {asked}")
    return {"threshold": thresholds.pop(), "note": note, "variants": variants}


def breaking_table(record: dict) -> str:
    """A breaking-points file: per sweep the values asked and, per variant, the first value whose
    total success fell below the threshold (with that success), or how far it held."""
    variants = list(record["variants"])
    threshold = percent(record["threshold"])
    lines = ["| factor | values | " + " | ".join(variants) + " |", "|" + "---|" * (2 + len(variants))]
    for k, first in enumerate(record["variants"][variants[0]]["sweeps"]):
        cells = []
        for variant in variants:
            sweep = record["variants"][variant]["sweeps"][k]
            point = sweep["breaking_point"]
            if point is None:
                cells.append(f"held to {sweep['points'][-1]['value']:g}")
            else:
                below = next(p for p in sweep["points"] if p["value"] == point)
                cells.append(f"**{point:g}** ({percent(below['success']['total'])})")
        values = ", ".join(f"{v:g}" for v in first["values_asked"])
        name = first["label"] if first["sweep"] == first["factor"] else f"{first['label']} [{first['sweep']}]"
        lines.append(f"| {name} | {values} | " + " | ".join(cells) + " |")
    trials = sorted({p["trials"] for v in record["variants"].values() for s in v["sweeps"] for p in s["points"]})
    baselines = [
        f"{variant} {percent(v['baseline']['success']['total'])} %"
        for variant, v in record["variants"].items()
        if "baseline" in v
    ]
    lines += [
        "",
        f"Breaking point: the first value, from the mildest out, at which total success falls below "
        f"{threshold} % (in brackets); {'/'.join(map(str, trials))} trials per value; {record['note']}."
        + (f" Unshifted: {', '.join(baselines)}." if baselines else ""),
    ]
    return "\n".join(lines)


def shift_points(record: dict) -> dict:
    """A breaking-points file as a shifts file's points (factor, value, trials, success per variant),
    for the figure; a shifts file as it is."""
    if "threshold" not in record:
        return record

    def points(variant: dict) -> list[dict]:
        out = []
        for sweep in variant["sweeps"]:
            if "baseline" in variant:  # each curve from the factor's unshifted value
                base = variant["baseline"]
                value = unshifted_value(sweep["factor"])
                out.append({"factor": sweep["factor"], "value": value, **{k: base[k] for k in ("trials", "success")}})
            out += [{"factor": sweep["factor"], **p} for p in sweep["points"]]
        return out

    return {
        "threshold": record["threshold"],
        "variants": {label: points(variant) for label, variant in record["variants"].items()},
    }
