"""Collecting demonstrations: many recorded episodes of a task, resumable, over worker processes.

Episode ``i`` of a collection uses object ``objects[i % len(objects)]`` and seed
``seed · 100000 + i``, and is written to ``episode_{i:03d}_{object}.hdf5`` (atomically). A file
that is already complete is kept and skipped, so an interrupted collection resumes where it
stopped; an incomplete one (``*.partial``, or a truncated file) is redone.
"""

from __future__ import annotations

import dataclasses as dc
import multiprocessing
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from biact_drake.config import CameraConfig, RecorderConfig, StationConfig
from biact_drake.episodes import EpisodeFormatError, open_episode, write_episode
from biact_drake.tasks import get_task
from biact_drake.tasks.drawer import STAGES as DRAWER_STAGES
from biact_drake.tasks.objects import check_objects
from biact_drake.tasks.pick_place import STAGES


@dc.dataclass(frozen=True)
class EpisodeJob:
    index: int
    task: str
    object_name: str
    seed: int
    path: Path


@dc.dataclass
class EpisodeSummary:
    index: int
    object_name: str
    steps: int
    duration: float
    stages: dict[str, bool]
    wall_seconds: float  # 0 for an episode found on disk
    new: bool


def plan_collection(task: str, objects: Sequence[str], episodes: int, out: Path, seed: int = 0) -> list[EpisodeJob]:
    get_task(task)
    check_objects(objects)
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    jobs = []
    for i in range(episodes):
        name = objects[i % len(objects)]
        jobs.append(EpisodeJob(i, task, name, seed * 100000 + i, Path(out) / f"episode_{i:03d}_{name}.hdf5"))
    return jobs


def existing_summary(job: EpisodeJob) -> EpisodeSummary | None:
    """The summary of a complete episode already at ``job.path``, or None if it must be (re)done."""
    if not job.path.exists():
        return None
    try:
        with open_episode(job.path) as f:
            attrs = dict(f.attrs)
            steps = int(f["action"].shape[0])
    except (EpisodeFormatError, OSError, KeyError):
        return None
    stages = {key.removeprefix("success_"): bool(value) for key, value in attrs.items() if key.startswith("success_")}
    duration = float(attrs.get("duration_s", steps / float(attrs["record_rate_hz"])))
    return EpisodeSummary(job.index, job.object_name, steps, duration, stages, 0.0, new=False)


def _record(args: tuple[EpisodeJob, StationConfig, CameraConfig, RecorderConfig]) -> EpisodeSummary:
    job, config, cameras, recorder = args
    from biact_drake.tasks.demonstration import run_demonstration

    start = time.perf_counter()
    demo = run_demonstration(
        job.task, job.object_name, job.seed, config, record=True, cameras=cameras, recorder=recorder
    )
    write_episode(job.path, demo.episode)
    return EpisodeSummary(
        job.index, job.object_name, len(demo.episode), demo.duration, demo.stages, time.perf_counter() - start, True
    )


def collect(
    jobs: Sequence[EpisodeJob],
    config: StationConfig,
    cameras: CameraConfig,
    recorder: RecorderConfig | None = None,
    *,
    workers: int = 1,
) -> Iterator[EpisodeSummary]:
    """Records the jobs not yet on disk; yields one summary per job (found or new) as it is done."""
    recorder = recorder or RecorderConfig()
    todo = []
    for job in jobs:
        found = existing_summary(job)
        if found is not None:
            yield found
        else:
            job.path.parent.mkdir(parents=True, exist_ok=True)
            todo.append((job, config, cameras, recorder))
    if workers <= 1 or len(todo) <= 1:
        for item in todo:
            yield _record(item)
        return
    # Spawned workers: each builds its own Drake diagrams (nothing Drake-side is shared or pickled).
    with multiprocessing.get_context("spawn").Pool(min(workers, len(todo))) as pool:
        yield from pool.imap_unordered(_record, todo)


def summarize(summaries: Sequence[EpisodeSummary], wall_seconds: float) -> dict:
    """Totals of a collection: episodes, steps, durations and per-stage success of the demonstrations."""
    found = {stage for s in summaries for stage in s.stages}
    order = list(DRAWER_STAGES) + [stage for stage in STAGES if stage not in DRAWER_STAGES]
    stages = [stage for stage in order if stage in found] + sorted(found - set(order))
    durations = np.array([s.duration for s in summaries])
    new = [s for s in summaries if s.new]
    by_object = {}
    for name in sorted({s.object_name for s in summaries}):
        mine = [s for s in summaries if s.object_name == name]
        by_object[name] = {stage: float(np.mean([s.stages.get(stage, False) for s in mine])) for stage in stages}
    return {
        "episodes": len(summaries),
        "new_episodes": len(new),
        "steps": int(sum(s.steps for s in summaries)),
        "duration_s": {"min": float(durations.min()), "mean": float(durations.mean()), "max": float(durations.max())},
        "success": {stage: float(np.mean([s.stages.get(stage, False) for s in summaries])) for stage in stages},
        "success_by_object": by_object,
        "wall_seconds": wall_seconds,
        "episodes_per_minute": 60.0 * len(new) / wall_seconds if new and wall_seconds > 0 else None,
    }


def bench_collect(
    config: StationConfig | None = None, *, workers: int = 2, episodes: int = 2, image_size=(96, 128)
) -> dict:
    """Collection throughput (pick-and-place of the two trained objects) with ``workers`` vs 1 process."""
    import tempfile

    from biact_drake.tasks.objects import TRAINED_OBJECTS

    config = config or StationConfig()
    cameras = CameraConfig(height=image_size[0], width=image_size[1])
    result = {}
    for n in sorted({1, workers}):
        with tempfile.TemporaryDirectory() as out:
            jobs = plan_collection("pick_place", TRAINED_OBJECTS, episodes, Path(out))
            start = time.perf_counter()
            list(collect(jobs, config, cameras, workers=n))
            result[n] = 60.0 * episodes / (time.perf_counter() - start)
    return {
        "episodes_per_minute": {str(n): rate for n, rate in result.items()},
        "speedup": result[max(result)] / result[1],
        "image_size": f"{image_size[0]}x{image_size[1]}",
        "episodes_per_run": episodes,
    }
