"""Benchmarks of the autonomous station and of evaluation (commands, not tests): figures measured
in one run."""

from __future__ import annotations

import time
from collections.abc import Sequence

from biact_drake.station.bench import time_per_step
from biact_drake.station.config import StationConfig


class _TimedPolicy:
    """Wraps a policy and adds up the wall time of its queries since the last :meth:`reset`."""

    def __init__(self, policy):
        self.policy = policy
        self.chunk_size, self.action_dim, self.cameras = policy.chunk_size, policy.action_dim, policy.cameras
        self.name = getattr(policy, "name", "policy")
        self.reset()

    def reset(self):
        self.seconds, self.calls = 0.0, 0

    def predict(self, state, images):
        start = time.perf_counter()
        chunk = self.policy.predict(state, images)
        self.seconds += time.perf_counter() - start
        self.calls += 1
        return chunk


def bench_autonomous(
    config: StationConfig | None = None,
    *,
    policy_path=None,
    duration: float = 3.0,
    trials: int = 2,
    workers: int = 2,
    threads: int = 2,
    backends: Sequence[str] = ("torch", "onnx"),
    time_cap: float | None = None,
) -> dict:
    """The autonomous station's cost, in one run, each network backend side by side (numbers, not
    pass/fail).

    - ``ratio``: µs per simulated 1 ms step of the autonomous diagram in chunk mode (images
      rendered only at queries) over the teleoperation diagram's, both on the pick-and-place scene
      (softball) for ``duration`` s; the teleop diagram has its scripted operator (a 100 Hz
      Python system), the autonomous one its policy (ditto).
    - the real-time factor of chunk and ensemble mode, per backend;
    - ensemble mode per 100 Hz step: render (the two images, timed apart), query (the network,
      its mean over the ``ensemble_queries_timed`` queries of the timed window) and the rest
      (simulation at 1 kHz and the system's own work: the total less the two), in ms, per backend;
    - trials per minute of an ensembled ``biact-drake eval`` with 1 and ``workers`` processes, per
      backend (the trials end when decided, so a policy that does its job sets their length).

    ``policy_path`` is a checkpoint (default: the shipped pick-and-place Bi-ACT); ``time_cap`` caps
    the throughput's trials (default: the task's, 1.5 × its longest demonstration). The flat keys
    (``real_time_factor``, ``ensemble_step_ms``, ``trials_per_minute``) are the default backend's.
    """
    import numpy as np
    import torch

    from biact_drake import evaluation as ev
    from biact_drake.autonomy.config import ExecutionConfig
    from biact_drake.autonomy.station import MakeAutonomousStation
    from biact_drake.policy.backends import resolve
    from biact_drake.policy.inference import ActPolicy
    from biact_drake.station.builders import MakeBilateralStation
    from biact_drake.station.cameras import rgb_array
    from biact_drake.tasks import get_task
    from biact_drake.tasks.grasping import ScriptedGraspOperator

    config = config or StationConfig()
    h = config.time_step
    task, name = get_task("pick_place"), "softball"
    plan = task.make_plan(name, 0, np.asarray(config.initial_positions))
    scene = task.make_scene(name, plan.object_pose)
    policy_path = policy_path or ev.shipped_policy("pick_place")
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    step_s, query_ms, queries = {}, {}, {}
    try:
        teleop = MakeBilateralStation(config, operator=ScriptedGraspOperator(plan), scene=scene)
        teleop_step = time_per_step(teleop, duration, h)
        for backend in backends:
            policy = ActPolicy.load(policy_path, backend=backend)
            backend = policy.backend_name
            cameras = ev.training_cameras(policy)
            step_s[backend] = {}
            for mode in ("chunk", "ensemble"):
                timed = _TimedPolicy(policy)
                station = MakeAutonomousStation(
                    config, policy=timed, execution=ExecutionConfig(mode=mode), scene=scene, cameras=cameras
                )
                # The query's mean over the timed window only: the warm-up's first queries set the
                # backend up (seconds on torch), which the step time leaves out too.
                step_s[backend][mode] = time_per_step(station, duration, h, on_warm=timed.reset)
                if mode == "ensemble":
                    query_ms[backend] = 1e3 * timed.seconds / timed.calls
                    queries[backend] = timed.calls
        render_ms = _render_ms(MakeAutonomousStation(config, scene=scene, cameras=cameras), policy.cameras, rgb_array)
    finally:
        torch.set_num_threads(previous_threads)

    throughput = {}
    jobs = ev.plan_trials("pick_place", [name], trials, seed=9)
    for backend in step_s:
        setup = ev.EvalSetup(
            policy=str(policy_path),
            task="pick_place",
            config=config,
            execution=ExecutionConfig(mode="ensemble"),
            backend=backend,
            time_cap=time_cap,
        )
        throughput[backend] = {}
        for n in sorted({1, workers}):
            start = time.perf_counter()
            list(ev.run_trials(setup, jobs, workers=n))
            throughput[backend][str(n)] = 60.0 * len(jobs) / (time.perf_counter() - start)

    def ensemble_step(backend: str) -> dict:
        total = 1e3 * step_s[backend]["ensemble"] * 10  # 10 control steps per policy step
        return {
            "total": total,
            "render": render_ms,
            "query": query_ms[backend],
            "simulation": total - render_ms - query_ms[backend],
        }

    default = resolve("auto") if resolve("auto") in step_s else next(iter(step_s))
    return {
        "teleop_step_us": teleop_step * 1e6,
        "chunk_step_us": step_s[default]["chunk"] * 1e6,
        "ratio": step_s[default]["chunk"] / teleop_step,
        "real_time_factor": {"teleop": h / teleop_step, **{mode: h / s for mode, s in step_s[default].items()}},
        "real_time_factor_by_backend": {b: {mode: h / s for mode, s in modes.items()} for b, modes in step_s.items()},
        "ensemble_step_ms": ensemble_step(default),
        "ensemble_step_ms_by_backend": {b: ensemble_step(b) for b in step_s},
        "ensemble_queries_timed": queries,
        "trials_per_minute": throughput[default],
        "trials_per_minute_by_backend": throughput,
        "trial_seconds": time_cap or ev.TIME_CAP_FACTOR * task.duration_range[1],
        "image_size": f"{cameras.height}x{cameras.width}",
        "policy": str(policy_path),
        "backend": default,
        "duration_s": duration,
        "threads": threads,
    }


def _render_ms(station, camera_names, rgb_array, renders: int = 30) -> float:
    """ms to render both images of ``station`` once, its pose changed before every render."""
    context = station.CreateDefaultContext()
    plant = station.GetSubsystemByName("plant")
    plant_context = plant.GetMyMutableContextFromRoot(context)
    q0 = plant.GetPositions(plant_context)
    ports = [station.GetOutputPort(f"{camera}_image") for camera in camera_names]
    for port in ports:  # the renderer's first frame sets it up
        rgb_array(port.Eval(context))
    start = time.perf_counter()
    for k in range(renders):
        plant.SetPositions(plant_context, q0 + 1e-4 * (k + 1))
        for port in ports:
            rgb_array(port.Eval(context))
    return 1e3 * (time.perf_counter() - start) / renders


def bench_ray(episode_dir, *, workers: int = 2, trials: int = 10) -> dict:
    """Trials per minute of the oracle (``replay:episode_dir``, its first ``trials`` episodes) through
    the local process pool and through a local Ray cluster, at the same worker count, in one run
    (Ray's start-up is timed apart, so the rates compare the two schedulers' overhead)."""
    from biact_drake import evaluation as ev
    from biact_drake.core.executor import connect_ray

    setup = ev.EvalSetup(policy=f"replay:{episode_dir}", task="pick_place")
    jobs = ev.plan_replay(episode_dir)[:trials]
    start = time.perf_counter()
    ray = connect_ray("local", num_cpus=workers)
    startup = time.perf_counter() - start
    rates = {}
    try:
        for name, scheduler in (("pool", None), ("ray", "local"), ("pool_again", None)):
            start = time.perf_counter()
            results = list(ev.run_trials(setup, jobs, workers=workers, ray=scheduler))
            rates[name] = 60.0 * len(results) / (time.perf_counter() - start)
    finally:
        ray.shutdown()
    return {
        "trials_per_minute": rates,
        "ray_over_pool": rates["ray"] / (0.5 * (rates["pool"] + rates["pool_again"])),
        "ray_startup_s": startup,
        "workers": workers,
        "trials": len(jobs),
    }
