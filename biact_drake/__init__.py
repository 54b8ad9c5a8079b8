"""biact-drake: a simulated Bi-ACT lab in Drake.

What a script needs, from one import (loaded on first use, so ``import biact_drake`` stays light
and does not load torch)::

    import biact_drake as bd

    station = bd.MakeAutonomousStation(bd.StationConfig(), policy=bd.ActPolicy.load(bd.shipped_policy("pick_place")),
                                       scene=..., cameras=...)

docs/design.md explains the pieces; the README lists the commands.
"""

import importlib

_EXPORTS = {
    # configs
    "StationConfig": "config",
    "CameraConfig": "config",
    "RecorderConfig": "config",
    "ExecutionConfig": "config",
    "PerturbationConfig": "config",
    "load_station_config": "config",
    "load_config": "config",
    # the stations
    "MakeBilateralStation": "station",
    "MakeAutonomousStation": "station",
    # tasks, demonstrations, episodes
    "TASKS": "tasks",
    "get_task": "tasks",
    "run_demonstration": "tasks.demonstration",
    "read_episode": "episodes",
    "write_episode": "episodes",
    "list_episodes": "episodes",
    "AddEpisodeRecorder": "recorder",
    # policies and their evaluation
    "ActPolicy": "policy.inference",
    "PolicyConfig": "policy.config",
    "load_policy_config": "policy.config",
    "BiActPolicySystem": "policy.system",
    "ReplayPolicy": "policy.oracle",
    "TemporalEnsembler": "policy.ensembler",
    "train": "policy.train",
    "EvalSetup": "evaluate",
    "plan_trials": "evaluate",
    "run_trial": "evaluate",
    "shipped_policy": "evaluate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return __all__
