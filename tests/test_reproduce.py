"""``biact-drake reproduce`` on a tiny plan: every stage runs and writes its outputs, and a rerun
after any stage redoes nothing that was complete."""

from __future__ import annotations

import json

import pytest
import yaml
from policy_support import tiny_config

from biact_drake import cli
from biact_drake.core.errors import UserError


@pytest.mark.slow
def test_a_tiny_reproduction_runs_every_stage_and_resumes(tmp_path, capsys):
    config = tmp_path / "tiny.yaml"
    # One demonstration (the foam ball, the first trained object): the run validates on it too.
    config.write_text(yaml.safe_dump(tiny_config(steps=3, val_every=3, val_fraction=0.5).to_dict()))
    out = tmp_path / "repro"
    args = ["reproduce", "--out", str(out), "--task", "pick_place", "--config", str(config), "--episodes", "1"]
    args += ["--seeds", "0", "--trials", "1", "--objects", "softball,canele", "--time-cap", "1", "--workers", "1"]

    # "Killed" after the collection stage: only collection has run.
    assert cli.main([*args, "--stages", "collect"]) == 0
    episodes = sorted((out / "data" / "pick_place").glob("*.hdf5"))
    assert len(episodes) == 1
    written = {path: path.stat().st_mtime_ns for path in episodes}
    capsys.readouterr()

    assert cli.main([*args, "--json"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert "collect pick_place: complete, kept" in captured.err
    assert {path: path.stat().st_mtime_ns for path in episodes} == written  # not recorded again
    for variant in ("bi_act", "no_force"):
        run = f"pick_place_{variant}_s0"
        assert (out / "runs" / run / "last.pt").is_file() and (out / "runs" / run / "loss.png").is_file()
        for name in ("results.json", "results.md", "results.csv", "results.png", "trials.jsonl"):
            assert (out / "eval" / run / name).is_file(), (run, name)
        assert (out / "logs" / f"train_{run}.log").is_file() and (out / "logs" / f"eval_{run}.log").is_file()
        by_object = summary["tasks"]["pick_place"][variant]["mean_by_object"]
        assert set(by_object) == {"softball", "canele"}
    report = (out / "results.md").read_text()
    assert report.count("paper Bi-ACT / w/o force") == 1
    # The object × run table: one column per run, one row per object and the total.
    header = next(line for line in report.splitlines() if line.startswith("| object | Bi-ACT, seed 0 |"))
    assert header.count("|") == 4
    runs = summary["tasks"]["pick_place"]["bi_act"]["runs"]
    assert set(runs[0]["total_by_object"]) == {"softball", "canele"}
    assert "| **all** |" in report
    assert "Demonstrations: 1 episode in" in report and "(foam_ball), grasp opening fitted." in report
    assert "Evaluated in chunk mode, the policy running to the time cap." in report
    assert (out / "results_pick_place.png").is_file() and (out / "summary.json").is_file()
    assert set(summary["stage_seconds"]) >= {"train pick_place_bi_act_s0", "eval pick_place_no_force_s0"}

    # Everything is complete: a rerun keeps it all.
    assert cli.main(args) == 0
    assert capsys.readouterr().out.count("complete, kept") == 5

    # Another task's report over the same directory keeps this task's results in it.
    assert cli.main(["reproduce", "--out", str(out), "--task", "drawer", "--stages", "report"]) == 0
    assert "## pick_place" in (out / "results.md").read_text()


def test_the_grasp_opening_and_object_colors_reach_the_collection(tmp_path):
    """A reproduction with the full opening collects with it, and does not count a fitted collection as done."""
    from biact_drake.evaluation.reproduce import ReproducePlan, plan_stages

    plan = ReproducePlan(out=tmp_path, tasks=("pick_place",), episodes=1, grasp_opening="full")
    (collect,) = [stage for stage in plan_stages(plan) if stage.kind == "collect"]
    assert collect.command[collect.command.index("--grasp-opening") + 1] == "full"
    assert collect.command[collect.command.index("--object-colors") + 1] == "own"
    assert not collect.done()
    painted = ReproducePlan(out=tmp_path, tasks=("pick_place",), episodes=1, object_colors="random")
    (collect,) = [stage for stage in plan_stages(painted) if stage.kind == "collect"]
    assert collect.command[collect.command.index("--object-colors") + 1] == "random"
    assert collect.command[collect.command.index("--stand-spread") + 1] == "0"
    spread = ReproducePlan(out=tmp_path, tasks=("pick_place",), episodes=1, stand_spread=0.03)
    (collect,) = [stage for stage in plan_stages(spread) if stage.kind == "collect"]
    assert collect.command[collect.command.index("--stand-spread") + 1] == "0.03"


def test_force_noise_in_the_plan_config_applies_to_bi_act_only(tmp_path):
    """The w/o-force run of a plan whose config adds force noise is the run without it (same
    config file), so one config trains both variants of a recipe and resumes either."""
    from biact_drake.evaluation.reproduce import ReproducePlan, plan_stages
    from biact_drake.policy.config import load_policy_config

    noisy = tmp_path / "noisy.yaml"
    noisy.write_text(yaml.safe_dump(tiny_config(augment_force_noise=0.5).to_dict()))
    plain = tmp_path / "plain.yaml"
    plain.write_text(yaml.safe_dump(tiny_config().to_dict()))
    out = tmp_path / "repro"
    plan_stages(ReproducePlan(out=out, tasks=("pick_place",), seeds=(0,), config=str(plain)))
    plan_stages(ReproducePlan(out=out, tasks=("pick_place",), seeds=(0,), variants=("no_force",), config=str(noisy)))
    assert load_policy_config(out / "configs" / "pick_place_no_force_s0.yaml").augment_force_noise == 0.0
    with pytest.raises(UserError, match="pick_place_bi_act_s0.yaml differs"):
        plan_stages(ReproducePlan(out=out, tasks=("pick_place",), seeds=(0,), config=str(noisy)))


def test_a_run_trained_with_another_config_is_not_a_completed_stage(tmp_path):
    """A finished run under DIR/runs whose checkpoint has another config than the plan's (a
    copied-in run, or one trained by hand) stops the plan instead of being reported as its."""
    import numpy as np

    from biact_drake.evaluation.reproduce import ReproducePlan, plan_stages
    from biact_drake.policy.checkpoint import Checkpoint, save_checkpoint
    from biact_drake.policy.processing import NormStats

    plan_config = tmp_path / "plan.yaml"
    plan_config.write_text(yaml.safe_dump(tiny_config(steps=5).to_dict()))
    plan = ReproducePlan(out=tmp_path / "repro", tasks=("pick_place",), seeds=(0,), variants=("bi_act",))
    plan.config = str(plan_config)
    (train,) = [stage for stage in plan_stages(plan) if stage.kind == "train"]
    assert not train.done()  # nothing trained yet

    def trained_with(config):
        stats = NormStats(np.zeros(15), np.ones(15), np.zeros(15), np.ones(15))
        run = tmp_path / "repro" / "runs" / "pick_place_bi_act_s0"
        run.mkdir(parents=True, exist_ok=True)
        save_checkpoint(run / "last.pt", Checkpoint(config=config, stats=stats, model={}, step=5, git_revision="x"))

    trained_with(tiny_config(steps=5))
    assert train.done()
    trained_with(tiny_config(steps=9))  # continued to more steps: still this plan's run
    assert train.done()
    trained_with(tiny_config(steps=5, augment_color=0.3))
    with pytest.raises(
        UserError, match=r"another config than .*pick_place_bi_act_s0.yaml \(fields \['augment_color'\]\)"
    ):
        train.done()


def test_an_evaluation_with_another_execution_is_not_a_completed_stage(tmp_path):
    """reproduce --stop-after reaches the evaluation, and an evaluation begun without it (or with
    another mode) stops the plan instead of being reported as the plan's."""
    from pydrake.common.yaml import yaml_dump_typed

    from biact_drake.autonomy.config import ExecutionConfig
    from biact_drake.evaluation.reproduce import ReproducePlan, plan_stages

    def eval_stage(**kwargs):
        plan = ReproducePlan(out=tmp_path, tasks=("pick_place",), seeds=(0,), variants=("bi_act",), **kwargs)
        (stage,) = [stage for stage in plan_stages(plan) if stage.kind == "eval"]
        return stage

    stopped = eval_stage(stop_after="demonstration")
    assert stopped.command[stopped.command.index("--stop-after") + 1] == "demonstration"
    assert "--stop-after" not in eval_stage().command
    log = tmp_path / "eval" / "pick_place_bi_act_s0" / "trials.jsonl"
    log.parent.mkdir(parents=True)
    signature = {"policy": "p.pt", "execution_config": yaml_dump_typed(ExecutionConfig()), "time_cap": None}
    log.write_text(json.dumps({"signature": signature}) + "\n")
    assert not eval_stage().done()  # begun with the plan's execution, not finished
    with pytest.raises(UserError, match="another execution_config"):
        stopped.done()
    with pytest.raises(UserError, match="another execution_config"):
        eval_stage(mode="ensemble").done()
    with pytest.raises(UserError, match="another time_cap"):
        eval_stage(time_cap=3.0).done()
