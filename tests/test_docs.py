"""The docs say what their files say: every generated table is regenerated here from the summary
files committed beside it (a table edited by hand, or a file changed without its table, fails),
the front page has no table that is not generated, and the README fits a screen or two."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from biact_drake.evaluation.study import _MARKER, render_tables

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "docs" / "study").glob("*.md"))]
# The front pages: every number in a table there is generated from a file.
GENERATED_ONLY = [ROOT / "README.md", ROOT / "docs" / "results.md"]


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_marked_table_is_what_its_files_say(path):
    text = path.read_text()
    for match in _MARKER.finditer(text):
        for group in match.group(3).split():
            for name in group.split(","):
                assert (path.parent / name).is_file(), f"{path.name}: a table's file {name} is not committed"
    assert render_tables(text, path.parent) == text, (
        f"{path.name}: regenerate it: python -m biact_drake.evaluation.study {path}"
    )


@pytest.mark.parametrize("path", GENERATED_ONLY, ids=lambda p: p.name)
def test_the_front_pages_have_no_table_typed_by_hand(path):
    text = path.read_text()
    outside = _MARKER.sub("", text)
    rows = [line for line in outside.splitlines() if re.match(r"\s*\|.*\|\s*$", line)]
    assert rows == [], f"{path.name}: table rows outside a <!-- table --> marker: {rows[:3]}"


def test_the_readme_and_the_front_page_stay_short():
    readme = (ROOT / "README.md").read_text().splitlines()
    assert len(readme) <= 130
    # The two commands and the result on the first screen or so (the result's table starts there).
    assert readme.index("<!-- test-command -->") < 40
    assert next(i for i, line in enumerate(readme) if line.startswith("<!-- table: paper")) < 50
    assert len((ROOT / "docs" / "results.md").read_text().splitlines()) <= 300


def test_a_breaking_table_says_where_each_variant_broke_or_how_far_it_held():
    from biact_drake.evaluation.breaking import breaking_table

    def sweep(totals, point):
        values = [0.5, 0.25, 0.1][: len(totals)]
        points = [{"value": v, "trials": 25, "success": {"total": t}} for v, t in zip(values, totals, strict=True)]
        return {"sweep": "light_down", "factor": "light", "label": "light intensity (× nominal)",
                "values_asked": [0.5, 0.25, 0.1], "points": points, "breaking_point": point}  # fmt: skip

    # A held every value asked; B stopped at its second.
    record = {
        "threshold": 0.9,
        "note": "made up",
        "variants": {"A": {"sweeps": [sweep([1.0, 0.92, 0.96], None)]}, "B": {"sweeps": [sweep([0.96, 0.88], 0.25)]}},
    }
    row = breaking_table(record).splitlines()[2]
    assert row == "| light intensity (× nominal) [light_down] | 0.5, 0.25, 0.1 | held to 0.1 | **0.25** (88) |"


def test_a_shifts_file_is_drawn_and_variants_with_other_points_are_refused(tmp_path):
    import copy
    import json

    from biact_drake.evaluation.study import plot_shifts, shifts_table

    record = json.loads((ROOT / "docs" / "study" / "data" / "shifts_shipped_pair.json").read_text())
    assert plot_shifts(record, tmp_path / "shifts.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    other = copy.deepcopy(record)
    other["variants"]["w/o force"][0]["value"] += 1
    with pytest.raises(ValueError, match="must share their points"):
        shifts_table(other)


def test_the_papers_total_beside_a_subset_is_its_mean_over_those_objects():
    """A pick-and-place table of some of the nine objects sets the paper's mean over those
    objects beside its total, not the paper's nine-object total."""
    from biact_drake.evaluation.study import PAPER_TOTAL, paper_table

    def record(objects):
        return {
            "task": "pick_place",
            "label": "run",
            "trials": 5,
            "eval_seed_set": 2,
            "success": {"total": 1.0},
            "success_by_object": {name: {"total": 1.0} for name in objects},
        }

    subset = ["canele", "glue_jar"]
    means = [sum(PAPER_TOTAL[name][k] for name in subset) / len(subset) for k in (0, 1)]
    assert f"| **all** | 100 | {means[0]:.1f} | {means[1]:.1f} |" in paper_table([record(subset)])
    nine = [f"{sum(p[k] for p in PAPER_TOTAL.values()) / 9:.1f}" for k in (0, 1)]
    assert nine == ["91.1", "77.8"]  # the paper's own totals
    assert f"| **all** | 100 | {nine[0]} | {nine[1]} |" in paper_table([record(PAPER_TOTAL)])


def test_a_seeds_table_reads_each_runs_seed_from_its_label_and_sets_the_paper_beside_pick_and_place_only():
    from biact_drake.evaluation.study import seeds_table

    def record(task, label, rate):
        return {
            "task": task,
            "label": label,
            "success": {"total": rate},
            "success_by_object": {"ball_soft": {"total": rate}},
        }

    grips = [[record("grip_by_feel", f"Bi-ACT, seed {s}, ensembled", r) for s, r in ((0, 0.4), (1, 0.6))]]
    table = seeds_table(grips)
    assert table.splitlines()[0] == "| object | Bi-ACT, ensembled, seeds 0 / 1 | Bi-ACT, ensembled mean |"
    assert table.splitlines()[-1] == "| **all** | 40 / 60 | 50.0 |"
    pick_place = seeds_table([[record("pick_place", "w/o force seed 2", 1.0)]])
    assert pick_place.splitlines()[0].endswith("| w/o force mean | paper Bi-ACT / w/o force |")
    with pytest.raises(ValueError, match="names its training seed"):
        seeds_table([[record("grip_by_feel", "Bi-ACT, ensembled", 0.4)]])
    with pytest.raises(ValueError, match="one variant's seeds"):
        seeds_table([[*grips[0], record("grip_by_feel", "w/o force, seed 2, ensembled", 0.4)]])
    with pytest.raises(ValueError, match="one task"):
        seeds_table([grips[0], [record("pick_place", "w/o force seed 0", 1.0)]])


def test_the_study_command_takes_no_flag_for_a_document(tmp_path, capsys):
    """``--help`` prints the usage; an unknown flag is refused, not opened as a file to rewrite."""
    from biact_drake.evaluation.study import main

    assert main(["--help"]) == 0 and "regenerates the docs' tables" in capsys.readouterr().out
    doc = tmp_path / "doc.md"
    doc.write_text("no tables\n")
    assert main([str(doc), "--plot"]) == 2 and "--plot-shifts" in capsys.readouterr().err
    assert main([]) == 2
    assert doc.read_text() == "no tables\n"


def test_the_grips_command_refuses_a_touch_rate_it_cannot_run(tmp_path, capsys):
    """``--grips OUT FIRST N TOUCH_RATE``: a rate that is not a number, or not below the
    demonstrator's closing rate, is refused before any demonstration runs and nothing is written."""
    from biact_drake.evaluation.study import main

    out = tmp_path / "grips.json"
    assert main(["--grips", str(out), "1000", "1", "fast"]) == 2 and "usage" in capsys.readouterr().err
    assert main(["--grips", str(out), "1000", "1", "0.9"]) == 2 and "touch rate" in capsys.readouterr().err
    assert not out.exists()
