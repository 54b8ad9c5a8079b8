"""Collecting demonstrations: many recorded episodes of a task, resumable, over worker processes.

Episode ``i`` of a collection uses object ``objects[i % len(objects)]`` and seed
``seed · 100000 + i``, and is written to ``episode_{i:03d}_{object}.hdf5`` (atomically). A file
that is already complete is kept and skipped, so an interrupted collection resumes where it
stopped; an incomplete one (``*.partial``, or a truncated file) is redone. A complete file made by
another collection (another task, seed, image size, station or camera config) is an error, so
two collections never mix in one folder.

With ``object_colors="random"`` each episode's object is painted, in the cameras' images only, a
colour drawn from the collection seed and the episode index (each channel uniform in
:data:`RANDOM_COLOR_RANGE`; recorded as the episode's ``object_color``), so that a policy trained
on them cannot tell the objects apart, or place its grasp, by their colour or brightness.

With a ``stand_spread`` of R metres each episode's stand, with the object on it and the
operator's approach, is moved by an offset drawn uniformly from the disc of radius R (from the
collection seed and the episode index; recorded as ``stand_offset``): demonstrations that start
from other places, for a policy that has to find the object rather than remember where it was.

With a ``nudge`` of N mm each episode's object is nudged with its stand during the approach by a
distance drawn uniformly from [0, N] mm (from the collection seed and the episode index; recorded
as ``nudge_mm``), in the direction and at the moment an evaluation's nudge of the episode's seed
has, and the scripted operator re-grasps it where it went
(:func:`biact_drake.tasks.pick_place.make_pick_place_plan`): demonstrations of following a moved
object.
"""

from __future__ import annotations

import dataclasses as dc
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from biact_drake.core.errors import UserError
from biact_drake.data.config import RecorderConfig
from biact_drake.data.episodes import (
    ATTRIBUTE_DEFAULTS,
    OWN_COLOR,
    EpisodeFormatError,
    comparable_attribute,
    open_episode,
    plain_attribute,
    write_episode,
)
from biact_drake.station.config import CameraConfig, StationConfig
from biact_drake.tasks import get_task
from biact_drake.tasks.drawer import STAGES as DRAWER_STAGES
from biact_drake.tasks.grip_by_feel import check_touch_rate
from biact_drake.tasks.objects import check_objects
from biact_drake.tasks.pick_place import STAGES, check_grasp_opening

OBJECT_COLORINGS = ("own", "random")
# Each channel of a random object colour (R, G, B) is drawn uniformly from this range.
RANDOM_COLOR_RANGE = (0.1, 1.0)
# The largest stand spread a collection takes (m): the arm's reach about the stand.
MAX_STAND_SPREAD = 0.05
# The largest nudge a collection takes (mm): the re-grasp is checked to 30 mm on the nine objects.
MAX_NUDGE_MM = 40.0


@dc.dataclass(frozen=True)
class EpisodeJob:
    index: int
    task: str
    object_name: str
    seed: int
    path: Path
    grasp_opening: str = "fitted"  # how the scripted operator opens the gripper (pick_place.GRASP_OPENINGS)
    object_color: tuple[float, float, float] | None = None  # painted in the images; None: the object's own
    stand_offset: tuple[float, float] = (0.0, 0.0)  # m, world x and y: where the stand is moved
    nudge_mm: float = 0.0  # the object nudged this far during the approach, the operator following it
    touch_rate: float = 0.0  # rad/s: the demonstrator touches the object this gently first (0: no touch)


@dc.dataclass
class EpisodeSummary:
    index: int
    object_name: str
    steps: int
    duration: float
    stages: dict[str, bool]
    wall_seconds: float  # 0 for an episode found on disk
    new: bool
    error: str | None = None  # why it could not be recorded (a Ray worker lost twice, an exception)

    @classmethod
    def failed(cls, item, message: str) -> EpisodeSummary:
        job = item[0]
        return cls(job.index, job.object_name, 0, 0.0, {}, 0.0, new=False, error=message)


def plan_collection(
    task: str,
    objects: Sequence[str],
    episodes: int,
    out: Path,
    seed: int = 0,
    grasp_opening: str = "fitted",
    object_colors: str = "own",
    stand_spread: float = 0.0,
    nudge_mm: float = 0.0,
    touch_rate: float = 0.0,
) -> list[EpisodeJob]:
    spec = get_task(task)
    check_objects(objects)
    check_grasp_opening(grasp_opening)
    if object_colors not in OBJECT_COLORINGS:
        raise ValueError(f"--object-colors must be one of {', '.join(OBJECT_COLORINGS)}, got {object_colors!r}")
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    check_stand_spread(stand_spread)
    if stand_spread:
        spec.check_stand_moves("--stand-spread")
    check_nudge(nudge_mm)
    if nudge_mm:
        spec.check_follows_nudge("--nudge")
    if touch_rate != 0:
        spec.check_takes_touch("--touch-rate")
        check_touch_rate(touch_rate)
    jobs = []
    for i in range(episodes):
        name = objects[i % len(objects)]
        path = Path(out) / f"episode_{i:03d}_{name}.hdf5"
        color = random_object_color(seed, i) if object_colors == "random" else None
        offset = random_stand_offset(seed, i, stand_spread) if stand_spread else (0.0, 0.0)
        nudge = random_nudge(seed, i, nudge_mm) if nudge_mm else 0.0
        jobs.append(
            EpisodeJob(i, task, name, seed * 100000 + i, path, grasp_opening, color, offset, nudge, float(touch_rate))
        )
    return jobs


def check_nudge(nudge_mm: float, error: type[Exception] = ValueError) -> None:
    if not (np.isfinite(nudge_mm) and 0.0 <= nudge_mm <= MAX_NUDGE_MM):
        raise error(f"--nudge must be in [0, {MAX_NUDGE_MM:g}] mm, got {nudge_mm}")


def random_nudge(seed: int, index: int, nudge_mm: float) -> float:
    """How far episode ``index`` of a collection with ``seed`` nudges its object: uniform in
    [0, ``nudge_mm``] mm, rounded to 0.1 mm (so that it reads back from the episode file exactly)."""
    rng = np.random.default_rng([seed, index, 2])  # apart from the colour's and the stand's draws
    return round(float(rng.uniform(0.0, nudge_mm)), 1)


def check_stand_spread(spread: float, error: type[Exception] = ValueError) -> None:
    if not (np.isfinite(spread) and 0.0 <= spread <= MAX_STAND_SPREAD):
        raise error(f"--stand-spread must be in [0, {MAX_STAND_SPREAD}] m, got {spread}")


def random_stand_offset(seed: int, index: int, spread: float) -> tuple[float, float]:
    """Where episode ``index`` of a collection with ``seed`` moves its stand: uniform in the disc of
    radius ``spread`` (m), rounded to 0.1 mm so that it reads back from the episode file exactly."""
    rng = np.random.default_rng([seed, index, 1])  # apart from the colour's draws
    # 0.1 mm inside the rim: rounding each coordinate moves the point by at most 0.071 mm.
    radius, angle = max(spread - 1e-4, 0.0) * np.sqrt(rng.uniform()), rng.uniform(-np.pi, np.pi)
    return (round(float(radius * np.cos(angle)), 4), round(float(radius * np.sin(angle)), 4))


def random_object_color(seed: int, index: int) -> tuple[float, float, float]:
    """The colour episode ``index`` of a collection with ``seed`` paints its object (3 decimals,
    so that it reads back from the episode file exactly)."""
    rng = np.random.default_rng([seed, index])
    return tuple(round(float(c), 3) for c in rng.uniform(*RANDOM_COLOR_RANGE, 3))


class CollectionMismatchError(UserError, ValueError):
    """A complete episode at a planned path belongs to another collection (task, seed, cameras, ...)."""


def job_attributes(job: EpisodeJob, config: StationConfig, cameras: CameraConfig, recorder: RecorderConfig) -> dict:
    """The attributes an episode recorded for ``job`` carries: what a kept file must match."""
    return {
        "task": job.task,
        "object": job.object_name,
        "seed": job.seed,
        "grasp_opening": job.grasp_opening,
        "object_color": OWN_COLOR if job.object_color is None else list(job.object_color),
        "stand_offset": list(job.stand_offset),
        "nudge_mm": float(job.nudge_mm),
        "touch_rate": float(job.touch_rate),
        "record_rate_hz": recorder.record_rate_hz,
        "force_filter_cutoff_hz": recorder.force_filter_cutoff_hz,
        "station_config": yaml_dump_typed(config),
        "camera_config": yaml_dump_typed(cameras),
    }


def existing_summary(job: EpisodeJob, expected: dict | None = None) -> EpisodeSummary | None:
    """The summary of a complete episode already at ``job.path``, or None if it must be (re)done.

    A complete file whose attributes differ from ``expected`` (:func:`job_attributes`) was made
    by another collection (another task, seed, image size, station or camera config): that is a
    :class:`CollectionMismatchError` naming the file and the difference, never a silent reuse.
    """
    if not job.path.exists():
        return None
    try:
        with open_episode(job.path) as f:
            attrs = {key: plain_attribute(value) for key, value in f.attrs.items()}
            steps = int(f["action"].shape[0])
    except (EpisodeFormatError, OSError, KeyError):
        return None
    for key, value in (expected or {}).items():
        found = attrs.get(key, ATTRIBUTE_DEFAULTS.get(key))
        found, value = comparable_attribute(key, found), comparable_attribute(key, value)
        if found != value:
            differ = _first_difference(found, value)
            raise CollectionMismatchError(
                f"{job.path} belongs to another collection: its {key} is {differ[0]!r}, this job's {differ[1]!r}; "
                "collect into a new --out directory (or delete the file to record it again)"
            )
    stages = {key.removeprefix("success_"): bool(value) for key, value in attrs.items() if key.startswith("success_")}
    duration = float(attrs.get("duration_s", steps / float(attrs["record_rate_hz"])))
    return EpisodeSummary(job.index, job.object_name, steps, duration, stages, 0.0, new=False)


def _first_difference(found, expected) -> tuple:
    """The two values, or for two YAML texts the first line where they differ."""
    if isinstance(found, str) and isinstance(expected, str) and "\n" in found + expected:
        for a, b in zip(found.splitlines() + [""], expected.splitlines() + [""], strict=False):
            if a != b:
                return a.strip(), b.strip()
    return found, expected


def _record(args: tuple[EpisodeJob, StationConfig, CameraConfig, RecorderConfig]) -> EpisodeSummary:
    job, config, cameras, recorder = args
    from biact_drake.data.demonstrations import run_demonstration

    start = time.perf_counter()
    demo = run_demonstration(
        job.task,
        job.object_name,
        job.seed,
        config,
        record=True,
        cameras=cameras,
        recorder=recorder,
        grasp_opening=job.grasp_opening,
        object_color=job.object_color,
        stand_offset=job.stand_offset,
        nudge_mm=job.nudge_mm,
        touch_rate=job.touch_rate,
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
    ray: str | None = None,
) -> Iterator[EpisodeSummary]:
    """Records the jobs not yet on disk; yields one summary per job (found or new) as it is done.

    The recordings run in this process, ``workers`` spawned processes, or Ray tasks (``ray``, see
    :mod:`biact_drake.executor`)."""
    from biact_drake.core.executor import Executor, run_jobs

    recorder = recorder or RecorderConfig()
    todo = []
    for job in jobs:
        found = existing_summary(job, job_attributes(job, config, cameras, recorder))
        if found is not None:
            yield found
        else:
            job.path.parent.mkdir(parents=True, exist_ok=True)
            todo.append((job, config, cameras, recorder))
    # Each worker builds its own Drake diagrams: nothing Drake-side is shared or pickled.
    yield from run_jobs(_record, todo, Executor(workers=workers, ray=ray), failure=EpisodeSummary.failed)


def summarize(summaries: Sequence[EpisodeSummary], wall_seconds: float) -> dict:
    """Totals of a collection: episodes, steps, durations and per-stage success of the demonstrations."""
    failed = [s for s in summaries if s.error is not None]
    summaries = [s for s in summaries if s.error is None]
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
        "failed": [{"index": s.index, "object": s.object_name, "error": s.error} for s in failed],
    }
