"""The study's tables, from the small summary files committed beside the docs.

An evaluation writes ``summary.json`` beside its ``results.json``: what ran (policy, task, mode,
evaluation seed set, trials, the trial seeds), on which code (git revision, Drake, torch), and
the success per object and stage, with the safety figures; no per-trial detail. Copied into
``docs/study/data/``, those files are the source of every results table under docs/: a table is
written between two markers naming its kind and files::

    <!-- table: paper data/shipped_bi_act_ensemble.json data/shipped_no_force_ensemble.json -->
    ... (generated) ...
    <!-- /table -->

``python -m biact_drake.evaluation.study docs/results.md [more.md ...]`` regenerates them in
place, and a test fails where a committed table differs from what its files give.

Kinds: ``paper`` (total success per object, one column per file, the paper's Bi-ACT and w/o-force
columns beside them), ``stages`` (one file's success per object and stage), ``seeds`` (groups of
files joined by commas, a variant's training seeds each: their values and mean per object),
``bench``, ``hw``, ``equality`` (the benchmarks' and the backend check's files), ``shifts``
(sweep points per variant), ``breaking`` (each variant's breaking point per factor, from
``sweep --until-below`` runs gathered by ``--breaking``) and ``grips`` (grip_by_feel's grips by
feel and by one angle, measured by :mod:`biact_drake.evaluation.grips`).
"""

from __future__ import annotations

import json
import math
import re
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from biact_drake.evaluation.breaking import breaking_record, breaking_table, shift_points
from biact_drake.evaluation.grips import grip_probe_table, grips_table, write_grip_probe, write_grips
from biact_drake.evaluation.summary import percent, summary_record

# The Bi-ACT paper's results (success %, total over the stages), Bi-ACT / w/o force.
PAPER_TOTAL = {
    "softball": (100, 80),
    "foam_ball": (100, 100),
    "table_tennis_ball": (100, 100),
    "eye_cream_jar": (100, 50),
    "canele": (80, 80),
    "soccer_ball": (90, 80),
    "honey_bottle": (90, 90),
    "bell_pepper": (80, 70),
    "glue_jar": (80, 50),
}
PAPER_DRAWER = 100  # % at every stage, Bi-ACT, 5 trials
_MARKER = re.compile(r"(<!-- table: (\w+) ([^>]*?) -->\n)(.*?)(<!-- /table -->)", re.S)


def _is_pick_place(records) -> bool:
    """Whether the table's records, all of one task (else an error), are pick-and-place: the one
    task the paper's figures go beside."""
    task = {record["task"] for record in records}
    if len(task) != 1:
        raise ValueError(f"a table's files are of one task, got {sorted(task)}")
    return task == {"pick_place"}


def _paper_means(objects) -> list[str]:
    """The paper's Bi-ACT and w/o-force means over those of ``objects`` it has (all nine: its own
    totals), or dashes if none."""
    shown = [PAPER_TOTAL[name] for name in objects if name in PAPER_TOTAL]
    return [f"{sum(p[k] for p in shown) / len(shown):.1f}" if shown else "–" for k in (0, 1)]


def paper_table(records: Sequence[dict]) -> str:
    """Total success (%) per object, one column per record (its label), the paper's beside them."""
    pick_place = _is_pick_place(records)
    objects = list(dict.fromkeys(name for record in records for name in record["success_by_object"]))
    header = ["object", *(record["label"] for record in records)]
    if pick_place:
        header += ["paper Bi-ACT", "paper w/o force"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name in objects:
        cells = [
            percent(r["success_by_object"][name]["total"]) if name in r["success_by_object"] else "–" for r in records
        ]
        if pick_place:
            cells += [str(v) for v in PAPER_TOTAL.get(name, ("–", "–"))]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    totals = [percent(record["success"]["total"]) for record in records]
    if pick_place:  # the paper's mean over this table's objects (all nine: its own total)
        totals += _paper_means(objects)
    lines.append("| **all** | " + " | ".join(totals) + " |")
    runs = {(r["trials"], r["eval_seed_set"]) for r in records}
    if len(runs) == 1:
        ((trials, seed_set),) = runs
        how = f"{trials} trials each, evaluation seed set {seed_set}"
    else:
        how = "; ".join(f"{r['label']}: {r['trials']} trials, seed set {r['eval_seed_set']}" for r in records)
    lines += ["", f"Total success (%): {how}."]
    if records[0]["task"] == "drawer":  # the paper has no other task (grip_by_feel is this lab's)
        lines[-1] += f" The paper: Bi-ACT {PAPER_DRAWER} % at every stage over 5 trials."
    return "\n".join(lines)


def stages_table(record: dict) -> str:
    """One record's success (%) per object and stage, Total last."""
    stages = list(record["success"])
    lines = [
        "| object | trials | " + " | ".join(s.capitalize() for s in stages) + " |",
        "|" + "---|" * (len(stages) + 2),
    ]
    for name, rates in record["success_by_object"].items():
        lines.append(
            f"| {name} | {record['trials_by_object'][name]} | " + " | ".join(percent(rates[s]) for s in stages) + " |"
        )
    lines.append(
        f"| **all** | {record['trials']} | " + " | ".join(percent(record["success"][s]) for s in stages) + " |"
    )
    return "\n".join(lines)


def _seed_label(label: str) -> tuple[str, str]:
    """A seed run's label split into its variant's name and its seed: "Bi-ACT seed 1" gives
    ("Bi-ACT", "1"), "Bi-ACT, seed 1, ensembled" ("Bi-ACT, ensembled", "1")."""
    match = re.fullmatch(r"(.*?),? seed (\d+)(,.*)?", label)
    if not match:
        raise ValueError(f"a seeds table's label names its training seed ('NAME seed N'), got {label!r}")
    return match.group(1) + (match.group(3) or ""), match.group(2)


def seeds_table(groups: Sequence[Sequence[dict]]) -> str:
    """Total success (%) per object of several training seeds of each variant: per group (a
    variant's seeds) the seeds' values "a / b / c" and their mean, the paper's beside them on
    pick-and-place (the paper has no other task's objects)."""
    pick_place = _is_pick_place([record for group in groups for record in group])
    objects = list(dict.fromkeys(name for group in groups for r in group for name in r["success_by_object"]))
    header = ["object"]
    for group in groups:
        labels = [_seed_label(r["label"]) for r in group]
        name = labels[0][0]
        if any(other != name for other, _ in labels):
            raise ValueError(f"a seeds table's group is one variant's seeds, got {[r['label'] for r in group]}")
        header += [f"{name}, seeds " + " / ".join(seed for _, seed in labels), f"{name} mean"]
    if pick_place:
        header += ["paper Bi-ACT / w/o force"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]

    def cells(rates):
        return [" / ".join(percent(rate) for rate in rates), f"{100 * sum(rates) / len(rates):.1f}"]

    for name in objects:
        row = [name]
        for group in groups:
            row += cells([r["success_by_object"][name]["total"] for r in group])
        if pick_place:
            row.append("{} / {}".format(*PAPER_TOTAL.get(name, ("–", "–"))))
        lines.append("| " + " | ".join(row) + " |")
    row = ["**all**"]
    for group in groups:
        row += cells([r["success"]["total"] for r in group])
    if pick_place:
        row.append(" / ".join(_paper_means(objects)))
    lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def bench_table(policy: dict, autonomous: dict) -> str:
    """The speed figures of one ``bench policy --json`` and one ``bench autonomous --json`` run: per
    config and thread count the query (ms) on each backend and their ratio; per backend the
    ensemble-mode step (render, query, simulation) and real-time factor, and evaluation trials per
    minute by workers."""
    runs = policy.get("runs", [policy])
    backends = list(runs[0]["query_ms_by_backend"])
    lines = [
        "| policy query | " + " | ".join(f"{b} ms" for b in backends) + " | torch / onnx |",
        "|" + "---|" * (len(backends) + 2),
    ]
    for run in runs:
        ms = run["query_ms_by_backend"]
        ratio = f"{ms['torch'] / ms['onnx']:.2f}×" if {"torch", "onnx"} <= ms.keys() else "–"
        size = "×".join(map(str, run["image_size"]))
        lines.append(
            f"| {run['config']} ({size}, {run['parameters_m']:.1f} M), {run['threads']} thread(s) | "
            + " | ".join(f"{ms[b]:.1f}" for b in backends)
            + f" | {ratio} |"
        )
    steps = autonomous["ensemble_step_ms_by_backend"]
    workers = sorted({w for rates in autonomous["trials_per_minute_by_backend"].values() for w in rates}, key=int)
    lines += [
        "",
        f"| ensemble mode ({autonomous['image_size']}) | render ms | query ms | simulation ms | real time | "
        + " | ".join(f"trials/min, {w} worker(s)" for w in workers)
        + " |",
        "|" + "---|" * (5 + len(workers)),
    ]
    for backend, step in steps.items():
        rtf = autonomous["real_time_factor_by_backend"][backend]["ensemble"]
        rates = autonomous["trials_per_minute_by_backend"][backend]
        lines.append(
            f"| {backend} | {step['render']:.1f} | {step['query']:.1f} | {step['simulation']:.1f} | {rtf:.2f}× | "
            + " | ".join(f"{rates[w]:.2f}" for w in workers)
            + " |"
        )
    return "\n".join(lines)


def hw_table(record: dict) -> str:
    """``bench hw --json``: per control rate the rate reached, the start jitter (ms) and why a run
    stopped or was refused."""
    lines = ["| rate | reached | jitter p50 / p95 / p99 ms | late / held periods | outcome |", "|---|---|---|---|---|"]
    for rate, r in record["rates"].items():
        jitter = r["jitter_ms"] or {}
        cells = (
            f"{r['loop_hz']:.0f} Hz" if r["periods"] else "–",
            " / ".join(f"{jitter[k]:.2f}" for k in ("p50", "p95", "p99")) if jitter else "–",
            f"{r['late_periods']} / {r['held_steps']}" if r["periods"] else "–",
            _outcome(r["stop_reason"], r["periods"]),
        )
        lines.append(f"| {rate} Hz | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _outcome(reason: str | None, periods: int) -> str:
    if not reason:
        return f"ran {periods} periods"
    return ("refused: " if not periods else f"stopped after {periods} periods: ") + reason.split(";")[0]


def equality_table(record: dict) -> str:
    """The same trials on two backends (``backend_equality.json``): each trial's stages on both,
    and whether they agree."""
    names = record["backends"]
    lines = ["| object | trial seed | " + " | ".join(names) + " | same |", "|" + "---|" * (3 + len(names))]
    same = 0
    for trial in record["trials"]:
        cells = [" ".join(stage if ok else "–" for stage, ok in trial[name].items()) for name in names]
        agree = len({tuple(trial[name].items()) for name in names}) == 1
        same += agree
        lines.append(
            f"| {trial['object']} | {trial['seed']} | " + " | ".join(cells) + f" | {'yes' if agree else '**no**'} |"
        )
    lines += ["", f"{same} of {len(record['trials'])} trials end with the same stages ({record['note']})."]
    return "\n".join(lines)


def shifts_table(record: dict) -> str:
    """Sweep points of several factors for each variant (``shifts_*.json``, built from each sweep's
    ``sweep.json``): pick and place success per factor value, one column pair per variant."""
    variants = list(record["variants"])
    points = [(point["factor"], point["value"], point["trials"]) for point in record["variants"][variants[0]]]
    header = "| factor | value | trials | " + " | ".join(f"{v} pick | {v} place" for v in variants) + " |"
    lines = [header, "|" + "---|" * (3 + 2 * len(variants))]
    for k, (factor, value, trials) in enumerate(points):
        cells = []
        for variant in variants:
            point = record["variants"][variant][k]
            if (point["factor"], point["value"], point["trials"]) != (factor, value, trials):
                raise ValueError(f"{variant}'s point {k} is not {factor}={value}: the variants must share their points")
            cells += [percent(point["success"]["pick"]), percent(point["success"]["place"])]
        lines.append(f"| {factor} | {value:g} | {trials} | " + " | ".join(cells) + " |")
    lines += ["", f"Success (%): {record['note']}."]
    return "\n".join(lines)


KINDS = {
    "paper": lambda records: paper_table(records),
    "stages": lambda records: stages_table(*records),
    "seeds": lambda groups: seeds_table(groups),
    "bench": lambda records: bench_table(*records),
    "hw": lambda records: hw_table(*records),
    "equality": lambda records: equality_table(*records),
    "shifts": lambda records: shifts_table(*records),
    "grips": lambda records: grips_table(*records),
    "grip_probe": lambda records: grip_probe_table(*records),
    "breaking": lambda records: breaking_table(*records),
}


def render_tables(text: str, base: Path) -> str:
    """``text`` with every marked table regenerated from its files (relative to ``base``)."""

    def render(match):
        kind, files = match.group(2), match.group(3).split()
        if kind not in KINDS:
            raise ValueError(f"unknown table kind {kind!r}; the kinds are {', '.join(KINDS)}")

        def load(name: str) -> dict:
            return json.loads((base / name).read_text())

        # A "seeds" table's files come in groups, one per variant, its seeds joined by commas.
        records = (
            [[load(n) for n in group.split(",")] for group in files] if kind == "seeds" else list(map(load, files))
        )
        return match.group(1) + KINDS[kind](records) + "\n" + match.group(5)

    return _MARKER.sub(render, text)


def plot_shifts(record: dict, path: str | Path) -> Path:
    """A ``shifts`` file as a figure: place success against each factor's value, one panel per
    factor, every variant on each (with its value 0 point where the file gives one)."""
    from matplotlib.figure import Figure

    record = shift_points(record)
    variants = list(record["variants"])
    factors = list(dict.fromkeys(point["factor"] for point in record["variants"][variants[0]]))
    columns = min(3, len(factors))
    rows = -(-len(factors) // columns)
    figure = Figure(figsize=(3.2 * columns, 2.6 * rows), layout="constrained")
    axes = figure.subplots(rows, columns, squeeze=False).ravel()
    for ax in axes[len(factors) :]:
        ax.set_visible(False)
    for ax, factor in zip(axes, factors, strict=False):
        for variant in variants:
            points = sorted(
                (p["value"], 100 * p["success"]["place"]) for p in record["variants"][variant] if p["factor"] == factor
            )
            ax.plot(*zip(*points, strict=True), "o-", label=variant)
        ax.set_xlabel(factor)
        ax.set_ylim(-5, 105)
        ax.axhline(100 * record.get("threshold", 0.9), color="gray", lw=0.5, ls="--")
    for ax in axes[::columns]:
        ax.set_ylabel("place success (%)")
    axes[0].legend()
    path = Path(path)
    figure.savefig(path, dpi=110)
    return path


def _number(text: str) -> float | None:
    """``text`` as a finite number, or None."""
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def main(args: Sequence[str]) -> int:
    """``python -m biact_drake.evaluation.study DOC.md ...`` regenerates the docs' tables;
    ``... --plot-shifts SHIFTS.json PNG`` draws a shifts (or breaking-points) file; ``... --grips
    OUT.json FIRST N [TOUCH_RATE]`` measures grip_by_feel's grips on N seeds from FIRST (with a touch
    rate, the gently touching demonstrator's only); ``... --grip-probe OUT.json
    NOTE POLICY EPISODE...`` probes whether a policy's τ̂ moves its grip; ``... --breaking OUT.json
    NOTE [--keep EARLIER.json] [--baseline LABEL=RESULTS.json ...] LABEL=DIR,DIR... LABEL=DIR,DIR...``
    gathers each variant's breaking-point sweeps into one file (after an earlier file's, if kept)."""
    if args[:1] == ["--grips"]:
        touch = _number(args[4]) if len(args) == 5 else 0.0
        if len(args) not in (4, 5) or not (args[2].isdigit() and args[3].isdigit()) or touch is None:
            print(
                "usage: python -m biact_drake.evaluation.study --grips OUT.json FIRST_SEED COUNT [TOUCH_RATE]",
                file=sys.stderr,
            )
            return 2
        from biact_drake.tasks.grip_by_feel import check_touch_rate

        try:
            check_touch_rate(touch)
        except ValueError as error:
            print(f"--grips: {error}", file=sys.stderr)
            return 2
        first, count = int(args[2]), int(args[3])
        print(f"wrote {write_grips(args[1], list(range(first, first + count)), touch)}")
        return 0
    if args[:1] == ["--grip-probe"]:
        if len(args) < 5:
            print(
                "usage: python -m biact_drake.evaluation.study --grip-probe OUT.json NOTE POLICY EPISODE...",
                file=sys.stderr,
            )
            return 2
        print(f"wrote {write_grip_probe(args[1], args[3], args[4:], note=args[2])}")
        return 0
    if args[:1] == ["--breaking"]:
        keep, baselines, pairs, rest = None, {}, [], list(args[3:])
        while rest:
            arg = rest.pop(0)
            if arg in ("--keep", "--baseline") and rest:
                value = rest.pop(0)
                if arg == "--keep":
                    keep = value
                else:
                    label, _, path = value.partition("=")
                    payload = json.loads(Path(path).read_text())
                    baselines[label] = summary_record(payload) if "summary" in payload else payload
            else:
                pairs.append(arg)
        if len(args) < 4 or not pairs or not all("=" in a for a in pairs):
            print(
                "usage: python -m biact_drake.evaluation.study --breaking OUT.json NOTE [--keep EARLIER.json] "
                "[--baseline LABEL=RESULTS.json ...] LABEL=DIR,DIR...",
                file=sys.stderr,
            )
            return 2
        kept = json.loads(Path(keep).read_text()) if keep else None
        sweeps = {label: [d for d in dirs.split(",") if d] for label, _, dirs in (a.partition("=") for a in pairs)}
        record = {
            **breaking_record(sweeps, args[2], kept, baselines),
            "command": shlex.join(["python", "-m", __spec__.name, *args]),
        }
        Path(args[1]).write_text(json.dumps(record, indent=1) + "\n")
        print(f"wrote {args[1]}")
        return 0
    if args[:1] == ["--plot-shifts"]:
        if len(args) != 3:
            print("usage: python -m biact_drake.evaluation.study --plot-shifts SHIFTS.json PNG", file=sys.stderr)
            return 2
        print(f"wrote {plot_shifts(json.loads(Path(args[1]).read_text()), args[2])}")
        return 0
    flags = [arg for arg in args if arg.startswith("-")]
    if flags or not args:  # --help, or a flag of none of the above: not a document to rewrite
        asked = flags in (["-h"], ["--help"])
        print(main.__doc__, file=sys.stdout if asked else sys.stderr)
        return 0 if asked else 2
    for path in map(Path, args):
        path.write_text(render_tables(path.read_text(), path.parent))
        print(f"regenerated the tables of {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
