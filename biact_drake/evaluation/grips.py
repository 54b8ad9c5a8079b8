"""grip_by_feel's grips measured: the demonstrator gripping by feel against the fixed-angle
baseline, on every member (``python -m biact_drake.evaluation.study --grips OUT.json FIRST N``;
the ``grips`` table kind of :mod:`biact_drake.evaluation.study` shows the file), and whether a
policy's τ̂ input moves its grip (``... --grip-probe OUT.json POLICY EPISODE...``; the
``grip_probe`` table kind)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def measure_grips(
    seeds: Sequence[int], squeezes: Sequence[float] | None = None, config=None, touch_rate: float = 0.0
) -> dict:
    """grip_by_feel's demonstrator, gripping by feel, and the fixed-angle baseline at each of
    ``squeezes`` (m past the surface; default BASELINE_SQUEEZES), on every member, one scripted
    demonstration per seed: per grip and member the success of each stage and the pads' peak
    squeeze (N, held CRUSH_HOLD s: ``peak_squeeze``). A summary record for the docs. With a
    ``touch_rate`` (rad/s), only the demonstrator that touches that gently first."""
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
    if touch_rate:
        grips = {f"by feel, touching at {touch_rate:g} rad/s": None}
    rows = []
    for grip, squeeze in grips.items():
        for name in MEMBERS:
            runs = []
            for seed in seeds:
                plan = None if squeeze is None else make_fixed_angle_plan(name, seed, home, squeeze)
                demo = run_scripted_demonstration("grip_by_feel", name, seed, config, plan=plan, touch_rate=touch_rate)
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
    record = {"task": "grip_by_feel", "seeds": list(seeds), "crush_force_n": CRUSH_FORCE, "rows": rows}
    return {**record, "touch_rate": float(touch_rate)} if touch_rate else record


def write_grips(path: str | Path, seeds: Sequence[int], touch_rate: float = 0.0) -> Path:
    """Measures grip_by_feel's grips (the demonstrator and the fixed-angle baseline, or with a
    ``touch_rate`` the gently touching demonstrator) on ``seeds`` and writes their summary file
    (with the code's revision)."""
    from biact_drake.policy.checkpoint import git_revision

    record = {**measure_grips(seeds, touch_rate=touch_rate), "git_revision": git_revision()}
    record["command"] = f"python -m biact_drake.evaluation.study --grips {path} {seeds[0]} {len(seeds)}"
    record["command"] += f" {touch_rate:g}" if touch_rate else ""
    path = Path(path)
    path.write_text(json.dumps(record, indent=1) + "\n")
    return path


def grips_table(record: dict) -> str:
    """grip_by_feel's grips (``measure_grips``): total success (%) per grip and member, with the
    range of the pads' peak squeeze over the trials."""
    members = list(dict.fromkeys(row["object"] for row in record["rows"]))
    grips = list(dict.fromkeys(row["grip"] for row in record["rows"]))
    rows = {(row["grip"], row["object"]): row for row in record["rows"]}
    lines = ["| grip | " + " | ".join(members) + " |", "|" + "---|" * (1 + len(members))]
    for grip in grips:
        cells = []
        for name in members:
            row = rows[grip, name]
            low, high = row["peak_squeeze_n"]
            cells.append(f"{100 * row['total']:.0f} ({low:.0f}-{high:.0f} N)")
        lines.append(f"| {grip} | " + " | ".join(cells) + " |")
    trials = {row["trials"] for row in record["rows"]}
    lines += [
        "",
        f"Total success (%) over {'/'.join(map(str, sorted(trials)))} scripted demonstrations per cell "
        f"(seeds {record['seeds'][0]}-{record['seeds'][-1]}), and the pads' peak squeeze; every ball "
        f"cracks above {record['crush_force_n']:g} N.",
    ]
    return "\n".join(lines)


# The demonstrator's hold: where its gripper command stays this close to its lowest value between
# the closing and the release (rad); a rise of RELEASE_RISE between two queries is the release.
HOLD_BAND = 0.05
RELEASE_RISE = 0.1
PROBE_EVERY_S = 0.1


def hold_window(command: np.ndarray) -> np.ndarray:
    """Indices of the grasp hold in a demonstration's gripper commands (one per query): after the
    full opening the command closes, holds and rises again at the release; the hold runs from the
    first command within HOLD_BAND of the closing's lowest to the release."""
    opened = int(np.argmax(command >= command.max() - 0.01))
    opened += int(np.argmax(command[opened:] < command.max() - 0.01))  # the closing starts
    rises = np.flatnonzero(np.diff(command[opened:]) > RELEASE_RISE)
    if not len(rises):
        raise ValueError("the episode's gripper command never rises again after its closing")
    release = opened + int(rises[0]) + 1
    lowest = command[opened:release].min()
    start = opened + int(np.argmax(command[opened:release] < lowest + HOLD_BAND))
    return np.arange(start, release)


def probe_grip(policy, path: str | Path) -> dict:
    """Along one scripted demonstration (gripping by feel), ``policy`` queried open loop every
    PROBE_EVERY_S with the recorded state and frames, as recorded and with τ̂ zeroed (``probe
    --force-scale 0``): the demonstrator's hold and the τ̂ it felt there, the policy's first
    planned gripper angle over the hold, where its chunk would close to from the hold's first
    query (the pads have just met the ball), each with and without τ̂, and the largest
    difference τ̂ makes to a first planned angle anywhere in the episode."""
    from biact_drake.core.config import JOINT_NAMES, NUM_JOINTS
    from biact_drake.data.episodes import read_episode
    from biact_drake.policy.probe import plan_along

    gripper = JOINT_NAMES.index("gripper")
    episode = read_episode(path)
    plans = {scale: plan_along(policy, episode, every_s=PROBE_EVERY_S, force_scale=scale) for scale in (1.0, 0.0)}
    indices = np.array([plan.index for plan in plans[1.0]])
    command = episode.action[indices, gripper]
    first = {scale: np.array([plan.chunk[0, gripper] for plan in runs]) for scale, runs in plans.items()}
    lowest = {scale: np.array([plan.chunk[:, gripper].min() for plan in runs]) for scale, runs in plans.items()}
    hold = hold_window(command)
    tau = episode.follower[indices, 2 * NUM_JOINTS + gripper]
    rate = episode.record_rate_hz
    return {
        "object": str(episode.attrs["object"]),
        "episode": Path(path).name,
        "seed": int(episode.attrs["seed"]),
        "queries": len(indices),
        "hold_s": [float(indices[hold[0]] / rate), float(indices[hold[-1]] / rate)],
        "demonstrator_hold_rad": float(command[hold].mean()),
        "felt_tau_hold_nm": float(tau[hold].mean()),
        "plan_hold_rad": float(first[1.0][hold].mean()),
        "plan_hold_without_tau_rad": float(first[0.0][hold].mean()),
        "plan_lowest_at_contact_rad": float(lowest[1.0][hold[0]]),
        "plan_lowest_at_contact_without_tau_rad": float(lowest[0.0][hold[0]]),
        "max_tau_effect_rad": float(np.abs(first[1.0] - first[0.0]).max()),
    }


def write_grip_probe(path: str | Path, policy_path: str, episodes: Sequence[str | Path], note: str = "") -> Path:
    """Probes ``policy_path`` along each of ``episodes`` (:func:`probe_grip`) and writes the summary file."""
    from biact_drake.policy.checkpoint import git_revision
    from biact_drake.policy.inference import ActPolicy

    policy = ActPolicy.load(policy_path)
    record = {
        "task": "grip_by_feel",
        "policy": str(policy_path),
        "every_s": PROBE_EVERY_S,
        "balls": [probe_grip(policy, episode) for episode in episodes],
        "git_revision": git_revision(),
        "note": note,
    }
    path = Path(path)
    path.write_text(json.dumps(record, indent=1) + "\n")
    return path


def grip_probe_table(record: dict) -> str:
    """The ``grip_probe`` table: per ball, the demonstrator's hold and the policy's grip, with and without τ̂."""
    lines = [
        "| ball | demonstrator holds at | felt τ̂ | plan over the hold | without τ̂ | chunk closes to at contact | without τ̂ |",
        "|---|---|---|---|---|---|---|",
    ]
    for ball in record["balls"]:
        lines.append(
            f"| {ball['object']} | {ball['demonstrator_hold_rad']:.2f} | {ball['felt_tau_hold_nm']:.2f} | "
            f"{ball['plan_hold_rad']:.2f} | {ball['plan_hold_without_tau_rad']:.2f} | "
            f"{ball['plan_lowest_at_contact_rad']:.2f} | {ball['plan_lowest_at_contact_without_tau_rad']:.2f} |"
        )
    largest = max(ball["max_tau_effect_rad"] for ball in record["balls"])
    lines += [
        "",
        f"Gripper angles in rad (smaller is closed further), τ̂ in N·m; the policy queried open loop every "
        f"{record['every_s']:g} s along one scripted demonstration per ball (seeds "
        f"{', '.join(str(b['seed']) for b in record['balls'])}); zeroing τ̂ moves a first planned angle "
        f"by at most {largest:.2f} rad anywhere in these episodes.",
    ]
    return "\n".join(lines)
