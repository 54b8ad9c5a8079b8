import dataclasses as dc
import json
import os
import shutil
from pathlib import Path

import pytest

# Notebooks and long loops shorten themselves under this flag.
os.environ.setdefault("BIACT_TEST_MODE", "1")
# One intra-op thread for torch (and OpenMP) in every pytest-xdist worker and every process a test
# starts: set before anything imports torch, whose default is a thread per core. Two workers with
# two threads each on this project's two cores spin against each other; measured, the
# input-ablation fixture trained in 52 s beside another test and in 22 s with this.
os.environ.setdefault("OMP_NUM_THREADS", "1")


# Module fixtures that cost seconds to build: under pytest-xdist (`--dist loadgroup`, pyproject's
# addopts) the tests that use one run on one worker, so it is built once, not once per worker.
COSTLY_MODULE_FIXTURES = {
    "trained_demos", "lockstep_contact", "overfit_run", "installed", "exported", "local_cluster",
    "free_run_logs", "contact_run", "browser", "cracked_rigid_ball", "bi_act_fit",
}  # fmt: skip


def pytest_collection_modifyitems(items):
    for item in items:
        for name in sorted(COSTLY_MODULE_FIXTURES & set(getattr(item, "fixturenames", ()))):
            item.add_marker(pytest.mark.xdist_group(f"{item.module.__name__}.{name}"))
    # The longest first (pyproject's `slow` marker), the rest in file order: xdist hands out work
    # in collection order, so a minute-long test collected last would run alone at the end while
    # the other worker idles. (The sort is stable and the same on every worker.)
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


@pytest.fixture(scope="session", autouse=True)
def _onnx_cache(tmp_path_factory):
    """Exported ONNX graphs of the tests' policies go to the session's temporary folder, not the
    user's cache (the subprocesses the tests start inherit the variable)."""
    os.environ["BIACT_DRAKE_CACHE"] = str(tmp_path_factory.mktemp("cache"))


@pytest.fixture
def torch_single_thread():
    """Torch on one thread: the machine has two cores, shared with whatever else runs."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def _built_once(tmp_path_factory, name: str, build) -> Path:
    """A folder built once per test session, however many pytest-xdist workers run it: the first
    worker to ask builds it under a lock in the session's common temporary folder, the others wait
    and reuse it. (Without xdist the folder is the session's own.)"""
    from filelock import FileLock

    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    folder = root / name
    with FileLock(str(root / f"{name}.lock")):
        if not (folder / ".complete").exists():
            if folder.exists():
                shutil.rmtree(folder)
            folder.mkdir()
            build(folder)
            (folder / ".complete").write_text("")
    return folder


@pytest.fixture(scope="session")
def pick_place_collection(tmp_path_factory):
    """Two recorded pick-and-place demonstrations (softball, foam ball) at 96×128, shared by the
    tests of collection, evaluation and the notebooks: (directory, jobs, summaries). Tests that
    change the files work on a copy."""
    from biact_drake.data.collect import EpisodeSummary, collect, plan_collection
    from biact_drake.station.config import CameraConfig, StationConfig

    def record(out: Path) -> None:
        jobs = plan_collection("pick_place", ["softball", "foam_ball"], 2, out)
        summaries = list(collect(jobs, StationConfig(), CameraConfig(height=96, width=128)))
        (out / "summaries.json").write_text(json.dumps([dc.asdict(s) for s in summaries]))

    out = _built_once(tmp_path_factory, "pick_place_episodes", record)
    jobs = plan_collection("pick_place", ["softball", "foam_ball"], 2, out)
    summaries = [EpisodeSummary(**s) for s in json.loads((out / "summaries.json").read_text())]
    return out, jobs, summaries


@pytest.fixture(scope="session")
def oracle_trials(pick_place_collection, tmp_path_factory):
    """The oracle's trials of the shared recordings (it redoes each demonstration), run in this
    process and in two worker processes: {"serial": [...], "pool": [...]}, each by trial index,
    shared by the evaluation and cluster tests."""
    import pickle

    from biact_drake import evaluation as ev

    directory, _, _ = pick_place_collection
    setup = ev.EvalSetup(policy=f"replay:{directory}", task="pick_place")

    def run(out: Path) -> None:
        jobs = ev.plan_replay(directory, "pick_place")
        trials = {
            "serial": sorted(ev.run_trials(setup, jobs), key=lambda r: r.index),
            "pool": sorted(ev.run_trials(setup, jobs, workers=2), key=lambda r: r.index),
        }
        (out / "trials.pickle").write_bytes(pickle.dumps(trials))

    return pickle.loads((_built_once(tmp_path_factory, "oracle_trials", run) / "trials.pickle").read_bytes())


@pytest.fixture(scope="session")
def tiny_checkpoint(pick_place_collection, tmp_path_factory):
    """A tiny policy trained for a few steps on the two recorded pick-and-place episodes (its run
    directory keeps snapshots at steps 10 and 20): RUN/last.pt."""

    def training(out: Path) -> None:
        import torch
        from policy_support import tiny_config

        from biact_drake.policy.train import train

        directory, _, _ = pick_place_collection
        config = tiny_config(image_height=96, image_width=128, steps=20, val_every=20, chunk_size=20)
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            train(directory, config, out, progress=False, log=lambda _: None, loader_workers=0, snapshot_every=10)
        finally:
            torch.set_num_threads(threads)

    return _built_once(tmp_path_factory, "tiny_policy", training) / "last.pt"
