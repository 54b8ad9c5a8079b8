"""grip_by_feel's grips measured: the demonstrator gripping by feel against the fixed-angle
baseline, on every member (``python -m biact_drake.evaluation.study --grips OUT.json FIRST N``;
the ``grips`` table kind of :mod:`biact_drake.evaluation.study` shows the file)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def measure_grips(seeds: Sequence[int], squeezes: Sequence[float] | None = None, config=None) -> dict:
    """grip_by_feel's demonstrator, gripping by feel, and the fixed-angle baseline at each of
    ``squeezes`` (m past the surface; default BASELINE_SQUEEZES), on every member, one scripted
    demonstration per seed: per grip and member the success of each stage and the pads' peak
    squeeze (N, held CRUSH_HOLD s: ``peak_squeeze``). A summary record for the docs."""
    from biact_drake.station.config import StationConfig
    from biact_drake.tasks.demonstration import run_scripted_demonstration
    from biact_drake.tasks.grip_by_feel import (
        BASELINE_SQUEEZES,
        CRUSH_FORCE,
        MEMBERS,
        STAGES,
        make_fixed_angle_plan,
        peak_squeeze,
    )

    config = config or StationConfig()
    squeezes = BASELINE_SQUEEZES if squeezes is None else squeezes
    home = np.asarray(config.initial_positions, dtype=float)
    grips = {"by feel": None, **{f"one angle, {1000 * s:g} mm": s for s in squeezes}}
    rows = []
    for grip, squeeze in grips.items():
        for name in MEMBERS:
            runs = []
            for seed in seeds:
                plan = None if squeeze is None else make_fixed_angle_plan(name, seed, home, squeeze)
                demo = run_scripted_demonstration("grip_by_feel", name, seed, config, plan=plan)
                runs.append((demo.stages, peak_squeeze(demo.times, demo.signals["follower_contact_torque"][:, -1])))
            rows.append(
                {
                    "grip": grip,
                    "object": name,
                    "trials": len(runs),
                    "success": {stage: float(np.mean([s[stage] for s, _ in runs])) for stage in STAGES},
                    "total": float(np.mean([all(s.values()) for s, _ in runs])),
                    "peak_squeeze_n": [float(min(p for _, p in runs)), float(max(p for _, p in runs))],
                }
            )
    return {"task": "grip_by_feel", "seeds": list(seeds), "crush_force_n": CRUSH_FORCE, "rows": rows}


def write_grips(path: str | Path, seeds: Sequence[int]) -> Path:
    """Measures grip_by_feel's grips (the demonstrator and the fixed-angle baseline) on ``seeds``
    and writes their summary file (with the code's revision)."""
    from biact_drake.policy.checkpoint import git_revision

    record = {**measure_grips(seeds), "git_revision": git_revision()}
    record["command"] = f"python -m biact_drake.evaluation.study --grips {path} {seeds[0]} {len(seeds)}"
    path = Path(path)
    path.write_text(json.dumps(record, indent=1) + "\n")
    return path
