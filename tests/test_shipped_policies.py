"""The shipped policies still do their jobs: one whole trial each, in its recorded mode, on an
object and seed it succeeds on in the re-measured tables (docs/results.md, evaluation seed set
0, trial 0). A change anywhere that breaks a shipped policy (the station, the command path, the
network's code, the checkpoint format) fails here."""

from __future__ import annotations

import pytest

from biact_drake import evaluation as ev
from biact_drake.autonomy.config import ExecutionConfig
from biact_drake.policy.inference import ActPolicy


@pytest.mark.slow
@pytest.mark.parametrize(
    ("task", "variant"), [("pick_place", "bi_act"), ("pick_place", "no_force"), ("drawer", "bi_act")]
)
def test_a_shipped_policy_succeeds_in_a_whole_trial(task, variant, torch_single_thread):
    path = ev.shipped_policy(task, variant)
    policy = ActPolicy.load(path)
    execution = ExecutionConfig(mode=ev.default_mode(path))
    assert execution.mode == "ensemble"
    (job,) = ev.plan_trials(task, ["foam_ball"], 1, seed=0)
    result = ev.run_trial(ev.EvalSetup(policy=str(path), task=task, execution=execution), job, policy)
    assert all(result.stages.values()), result.stages  # placed (the drawer: every stage)
    assert result.held_steps == 0 and result.stop_reason is None
    assert result.max_current_ratio < 1.0
    if task == "drawer":  # the done head stops it before the time cap
        assert result.done_s is not None
