"""Ray as the scale-out engine: the same jobs give the same results as the local pool, and a lost
worker costs only its job, retried once and then reported, never dropped."""

from __future__ import annotations

import dataclasses as dc
import os

import pytest

ray = pytest.importorskip("ray", reason="Ray is the optional extra '.[ray]' (the dev extra installs it)")

from biact_drake import evaluation as ev  # noqa: E402
from biact_drake.core.executor import Executor, connect_ray, run_jobs  # noqa: E402


@pytest.fixture(scope="module")
def local_cluster():
    connect_ray("local", num_cpus=2)
    yield
    ray.shutdown()


def test_ray_and_the_pool_give_identical_trials(pick_place_collection, oracle_trials, local_cluster):
    directory, _, _ = pick_place_collection
    setup = ev.EvalSetup(policy=f"replay:{directory}", task="pick_place", time_cap=None)
    jobs = ev.plan_replay(directory)
    pool = oracle_trials["pool"]  # the same trials through the local process pool
    cluster = sorted(ev.run_trials(setup, jobs, workers=2, ray="local"), key=lambda r: r.index)
    assert len(pool) == len(cluster) == 2
    for a, b in zip(pool, cluster, strict=True):
        assert a.error is None and b.error is None
        same = {f.name for f in dc.fields(a)} - {"wall_seconds"}
        assert {k: getattr(a, k) for k in same} == {k: getattr(b, k) for k in same}


def test_a_lost_worker_is_retried_once_then_reported(tmp_path, local_cluster):
    marker = tmp_path / "died_once"

    def dies_the_first_time(item):
        if item == "flaky" and not marker.exists():
            marker.write_text("x")
            os._exit(1)  # the worker process dies mid-job
        if item == "doomed":
            os._exit(1)
        return f"{item} done"

    results = list(
        run_jobs(
            dies_the_first_time,
            ["fine", "flaky", "doomed"],
            Executor(workers=2, ray="local", retries=1),
            failure=lambda item, message: f"{item} failed: {message}",
        )
    )
    assert len(results) == 3  # nothing dropped
    assert "fine done" in results and "flaky done" in results  # the flaky job ran again and finished
    (doomed,) = [r for r in results if r.startswith("doomed")]
    assert doomed.startswith("doomed failed: ") and "Worker" in doomed, doomed


def test_bench_ray_prints_one_json_object(pick_place_collection, local_cluster, capsys, tmp_path):
    """On the cluster already up: the pool, Ray and the pool again, one trial each, replaying the
    first second of a recorded demonstration (the figures are not checked, only the output; the
    benchmark shuts Ray down at its end, so this runs last in the module)."""
    import json

    from biact_drake import cli
    from biact_drake.data.episodes import read_episode, write_episode

    _, jobs, _ = pick_place_collection
    episode, n = read_episode(jobs[0].path), 100
    first_second = dc.replace(
        episode,
        follower=episode.follower[:n],
        action=episode.action[:n],
        leader=episode.leader[:n],
        images={camera: frames[:n] for camera, frames in episode.images.items()},
        plant_positions=None if episode.plant_positions is None else episode.plant_positions[:n],
        contact_torque=None if episode.contact_torque is None else episode.contact_torque[:n],
    )
    write_episode(tmp_path / jobs[0].path.name, first_second)
    capsys.readouterr()  # what Ray printed before (the lost worker above): not this command's output
    assert cli.main(["bench", "ray", str(tmp_path), "--workers", "2", "--trials", "1", "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1, out[:2000]
    figures = json.loads(out)
    assert set(figures["trials_per_minute"]) == {"pool", "ray", "pool_again"} and figures["trials"] == 1


@pytest.mark.parametrize(
    ("address", "says"),
    [
        ("auto", "no Ray cluster found at auto: start one with `ray start --head`, or use --ray local"),
        ("127.0.0.1:1", "no Ray head answers there"),
        ("nonsense", "not an address"),
    ],
)
def test_a_ray_cluster_that_is_not_there_is_one_line(address, says, tmp_path, capsys):
    """Before any work starts; no traceback (a running cluster would be joined instead)."""
    from biact_drake import cli

    if ray.is_initialized():
        ray.shutdown()
    assert cli.main(["collect", "--out", str(tmp_path), "--episodes", "1", "--ray", address]) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and len(err.splitlines()) == 1, err
    assert not list(tmp_path.iterdir())  # nothing was recorded
