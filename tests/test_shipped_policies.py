"""The shipped policies still do their jobs: one trial each, in its recorded mode, on an object
and seed it succeeds on in the re-measured tables (docs/results.md, evaluation seed set 0, trial
0). A change anywhere that breaks a shipped policy (the station, the command path, the network's
code, the checkpoint format) fails here. A pick-and-place trial runs as long as the task's longest
demonstration (ACT's own protocol; the tables run 1.5 times that): the shipped pair places by
7 s."""

from __future__ import annotations

import pytest

from biact_drake import evaluation as ev
from biact_drake.autonomy.config import ExecutionConfig
from biact_drake.policy.inference import ActPolicy
from biact_drake.tasks import get_task


@pytest.mark.slow
@pytest.mark.parametrize(
    ("task", "variant"), [("pick_place", "bi_act"), ("pick_place", "no_force"), ("drawer", "bi_act")]
)
def test_a_shipped_policy_succeeds_in_a_trial(task, variant, torch_single_thread):
    path = ev.shipped_policy(task, variant)
    policy = ActPolicy.load(path)
    execution = ExecutionConfig(mode=ev.default_mode(path))
    assert execution.mode == "ensemble"
    (job,) = ev.plan_trials(task, ["foam_ball"], 1, seed=0)
    # The drawer's done head ends its trial soon after the task is done: it runs in full.
    cap = get_task(task).duration_range[1] if task == "pick_place" else None
    setup = ev.EvalSetup(policy=str(path), task=task, execution=execution, time_cap=cap)
    result = ev.run_trial(setup, job, policy)
    assert all(result.stages.values()), result.stages  # placed (the drawer: every stage)
    assert result.held_steps == 0 and result.stop_reason is None
    assert result.max_current_ratio < 1.0
    if task == "drawer":  # the done head stops it before the time cap
        assert result.done_s is not None
