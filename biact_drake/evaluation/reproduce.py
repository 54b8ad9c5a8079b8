"""``biact-drake reproduce``: the Bi-ACT paper's experiments as one resumable pipeline.

Stages, each a ``biact-drake`` command run in its own process with its own log::

    collect   demonstrations per task (pick-and-place: softball + foam ball; drawer)
    train     every variant (Bi-ACT, w/o force) and training seed
    eval      every trained policy: pick-and-place on all nine objects, the drawer
    report    tables beside the paper's, plots, one summary

Layout under the output directory::

    data/<task>/                          episode files
    configs/<task>_<variant>_s<seed>.yaml the policy config each run trained with
    runs/<task>_<variant>_s<seed>/        last.pt, best.pt, loss.png
    eval/<task>_<variant>_s<seed>/        results.json/md/csv/png, trials.jsonl
    logs/<stage>.log                      what each stage printed
    results.md, results_<task>.png, summary.json

Every stage skips what is complete and resumes what was cut (collection keeps whole episode
files, training continues from ``last.pt``, evaluation from ``trials.jsonl``), so killing the
pipeline at any moment and running it again loses at most the work in progress.
"""

from __future__ import annotations

import dataclasses as dc
import json
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from biact_drake.core.errors import UserError
from biact_drake.evaluation.study import PAPER_DRAWER, PAPER_TOTAL

VARIANTS = {"bi_act": True, "no_force": False}  # variant -> use_force
VARIANT_LABELS = {"bi_act": "Bi-ACT", "no_force": "w/o force"}
STAGES = ("collect", "train", "eval", "report")


class ReproduceError(UserError, RuntimeError):
    """A stage failed; its log says why."""


@dc.dataclass
class ReproducePlan:
    """What to run. Defaults: the paper's counts at the cpu policy config."""

    out: Path
    tasks: tuple[str, ...] = dc.field(default_factory=lambda: tuple(_task_names()))
    variants: tuple[str, ...] = ("bi_act", "no_force")
    seeds: tuple[int, ...] = (0, 1)
    # The drawer, as in the paper: Bi-ACT only, one training seed (w/o force if listed here).
    drawer_variants: tuple[str, ...] = ("bi_act",)
    drawer_seeds: tuple[int, ...] = (0,)
    config: str = "cpu"
    episodes: int = 50
    grasp_opening: str = "fitted"  # how the scripted operator opens the gripper (pick_place.GRASP_OPENINGS)
    object_colors: str = "own"  # the objects' colour in the demonstrations' images (collect.OBJECT_COLORINGS)
    stand_spread: float = 0.0  # m: the demonstrations' stands moved within a disc of this radius
    nudge_mm: float = 0.0  # the demonstrations' objects nudged up to this far, the operator following
    touch_rate: float = 0.0  # rad/s: grip_by_feel's demonstrator touches gently first (0: no touch)
    trials: dict[str, int] = dc.field(default_factory=lambda: {"pick_place": 10, "drawer": 5})
    objects: dict[str, list[str]] | None = None  # task -> evaluated objects (default: nine / the drawer's)
    steps: int | None = None  # override the config's training steps
    checkpoint: str = "best"  # which checkpoint of a run is evaluated: best (validation loss) or last
    mode: str = "chunk"
    stop_after: str | None = None  # eval --stop-after: seconds, "demonstration", or None (never)
    workers: int = 2
    time_cap: float | None = None
    eval_seed: int = 0

    def __post_init__(self):
        self.out = Path(self.out)
        unknown = [v for v in (*self.variants, *self.drawer_variants) if v not in VARIANTS]
        if unknown:
            raise UserError(f"unknown variants {unknown}; the variants are {', '.join(VARIANTS)}")
        if self.checkpoint not in ("best", "last"):
            raise UserError(f"--checkpoint must be best or last, got {self.checkpoint!r}")
        if self.episodes < 1 or self.workers < 1 or any(n < 1 for n in self.trials.values()):
            raise UserError("episodes, workers and trials must be >= 1")
        from biact_drake.data.collect import check_nudge, check_stand_spread
        from biact_drake.tasks.grip_by_feel import check_touch_rate

        check_stand_spread(self.stand_spread, UserError)
        check_nudge(self.nudge_mm, UserError)
        check_touch_rate(self.touch_rate, UserError)

    def runs(self, task: str) -> list[tuple[str, int]]:
        """(variant, seed) of every training run of ``task``."""
        if task == "drawer":
            return [(v, s) for v in self.drawer_variants for s in self.drawer_seeds]
        return [(v, s) for v in self.variants for s in self.seeds]


def run_name(task: str, variant: str, seed: int) -> str:
    return f"{task}_{variant}_s{seed}"


@dc.dataclass
class Stage:
    kind: str  # one of STAGES
    name: str
    command: list[str]
    done: Callable[[], bool]
    log: Path


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "biact_drake.cli", *args]


def _policy_config_file(plan: ReproducePlan, task: str, variant: str, seed: int) -> Path:
    """Writes (once) the policy config of one run: the plan's config, its variant, seed and steps."""
    from pydrake.common.yaml import yaml_dump_typed

    from biact_drake.policy.config import load_policy_config

    path = plan.out / "configs" / f"{run_name(task, variant, seed)}.yaml"
    config = load_policy_config(plan.config)
    config.use_force = VARIANTS[variant]
    if not config.use_force:
        # w/o force reads no τ, so noise on τ does not apply: a config with force noise gives
        # the same w/o-force run as one without (and the same config file).
        config.augment_force_noise = 0.0
    config.seed = seed
    if plan.steps is not None:
        config.steps = plan.steps
    config.validate()
    text = yaml_dump_typed(config)
    # Compared as configs, not as text: a field added since with its default changes nothing.
    if path.exists() and load_policy_config(path) != config:
        raise UserError(f"{path} differs from this plan's config for that run: use another --out, or delete the run")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _trained(run_dir: Path, steps: int, config_file: Path) -> bool:
    """Whether the run has reached ``steps``. A run trained with another config than the plan's
    (steps aside) is an error, not a completed stage: its results would be reported as this
    plan's."""
    from biact_drake.policy.checkpoint import load_checkpoint
    from biact_drake.policy.config import load_policy_config
    from biact_drake.policy.train import config_differences

    last = run_dir / "last.pt"
    if not last.is_file():
        return False
    checkpoint = load_checkpoint(last)
    differ = config_differences(checkpoint.config, load_policy_config(config_file))
    if differ:
        raise UserError(
            f"{last} was trained with another config than {config_file} (fields {differ}): "
            "use another --out, or delete the run"
        )
    return checkpoint.step >= steps


def _evaluated(eval_dir: Path, trials: int, signature: dict) -> bool:
    """Whether ``eval_dir`` holds all ``trials``; an evaluation begun with another execution or
    time cap than ``signature``'s is refused rather than reported as the plan's."""
    from biact_drake.evaluation.runs import signature_differences

    path = eval_dir / "results.json"
    log = eval_dir / "trials.jsonl"
    if log.is_file():
        with log.open() as lines:
            first = json.loads(lines.readline() or "{}").get("signature", {})
        differ = signature_differences(first, signature)
        if differ:
            raise UserError(
                f"{eval_dir} was evaluated with another {' and '.join(differ)} than this plan's: "
                "give reproduce a new --out, or move that evaluation away"
            )
    return path.is_file() and json.loads(path.read_text())["summary"]["trials"] == trials


def plan_stages(plan: ReproducePlan) -> list[Stage]:
    """Every stage of the plan, in order, with the command that runs it and its completion test."""
    from pydrake.common.yaml import yaml_dump_typed

    from biact_drake.autonomy.config import ExecutionConfig
    from biact_drake.data.collect import existing_summary, job_attributes, plan_collection
    from biact_drake.data.config import RecorderConfig
    from biact_drake.policy.config import load_policy_config
    from biact_drake.station.config import CameraConfig, StationConfig
    from biact_drake.tasks import get_task

    policy = load_policy_config(plan.config)
    steps = plan.steps or policy.steps
    size = f"{policy.image_height}x{policy.image_width}"
    cameras = CameraConfig(height=policy.image_height, width=policy.image_width)
    logs = plan.out / "logs"
    stages: list[Stage] = []
    for task in plan.tasks:
        spec = get_task(task)
        data = plan.out / "data" / task
        # The spread moves only a stand that moves (the drawer's demonstrations stay as they are).
        spread = plan.stand_spread if spec.moves_stand else 0.0
        nudge = plan.nudge_mm if spec.follows_nudge else 0.0
        touch = plan.touch_rate if spec.takes_touch else 0.0
        jobs = plan_collection(
            task,
            list(spec.default_objects),
            plan.episodes,
            data,
            grasp_opening=plan.grasp_opening,
            object_colors=plan.object_colors,
            stand_spread=spread,
            nudge_mm=nudge,
            touch_rate=touch,
        )

        def collected(jobs=jobs):
            attrs = [job_attributes(job, StationConfig(), cameras, RecorderConfig()) for job in jobs]
            return all(existing_summary(job, a) is not None for job, a in zip(jobs, attrs, strict=True))

        command = _cli("collect", "--task", task, "--episodes", str(plan.episodes), "--out", str(data))
        command += ["--workers", str(plan.workers), "--camera-size", size]
        command += ["--grasp-opening", plan.grasp_opening, "--object-colors", plan.object_colors]
        command += ["--stand-spread", f"{spread:g}", "--nudge", f"{nudge:g}", "--json"]
        command += ["--touch-rate", repr(float(touch))] if touch else []  # exactly: the files must match
        stages.append(Stage("collect", f"collect {task}", command, collected, logs / f"collect_{task}.log"))
    for task in plan.tasks:
        for variant, seed in plan.runs(task):
            name = run_name(task, variant, seed)
            run_dir = plan.out / "runs" / name
            config_file = _policy_config_file(plan, task, variant, seed)
            command = _cli("train", "--data", str(plan.out / "data" / task), "--out", str(run_dir))
            command += ["--config", str(config_file)]
            if (run_dir / "last.pt").exists():
                command.append("--resume")
            stages.append(
                Stage(
                    "train",
                    f"train {name}",
                    command,
                    lambda d=run_dir, c=config_file: _trained(d, steps, c),
                    logs / f"train_{name}.log",
                )
            )
    for task in plan.tasks:
        objects = (plan.objects or {}).get(task) or get_task(task).objects_to_evaluate()
        trials = plan.trials.get(task, 10)
        for variant, seed in plan.runs(task):
            name = run_name(task, variant, seed)
            eval_dir = plan.out / "eval" / name
            checkpoint = plan.out / "runs" / name / f"{plan.checkpoint}.pt"
            command = _cli("eval", "--policy", str(checkpoint), "--task", task, "--objects", ",".join(objects))
            command += ["--trials", str(trials), "--seed", str(plan.eval_seed), "--mode", plan.mode]
            command += ["--workers", str(plan.workers), "--out", str(eval_dir), "--resume", "--json"]
            command += ["--label", f"{VARIANT_LABELS[variant]}, seed {seed}"]
            if plan.time_cap is not None:
                command += ["--time-cap", str(plan.time_cap)]
            if plan.stop_after is not None:
                command += ["--stop-after", str(plan.stop_after)]
            execution = ExecutionConfig(mode=plan.mode, stop_after_s=get_task(task).stop_time(plan.stop_after))
            signature = {"execution_config": yaml_dump_typed(execution), "time_cap": plan.time_cap}
            total = trials * len(objects)
            stages.append(
                Stage(
                    "eval",
                    f"eval {name}",
                    command,
                    lambda d=eval_dir, t=total, g=signature: _evaluated(d, t, g),
                    logs / f"eval_{name}.log",
                )
            )
    return stages


def run_stage(stage: Stage) -> float:
    """Runs one stage's command with its output in its log; returns the wall seconds."""
    stage.log.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with stage.log.open("a") as log:
        log.write(f"\n$ {' '.join(stage.command)}\n")
        log.flush()
        code = subprocess.run(stage.command, stdout=log, stderr=subprocess.STDOUT, check=False).returncode
    if code != 0:
        raise ReproduceError(f"stage '{stage.name}' failed (exit {code}); see {stage.log}")
    return time.perf_counter() - start


def reproduce(plan: ReproducePlan, *, stages: Sequence[str] = STAGES, progress=print) -> dict:
    """Runs (or resumes) the plan's stages of the kinds in ``stages``; returns the summary."""
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise UserError(f"unknown stages {unknown}; the stages are {', '.join(STAGES)}")
    plan.out.mkdir(parents=True, exist_ok=True)
    timing_path = plan.out / "logs" / "stage_seconds.json"
    timing = _read_timing(timing_path)
    work = [s for s in plan_stages(plan) if s.kind in stages]
    for k, stage in enumerate(work, 1):
        if stage.done():
            progress(f"[{k}/{len(work)}] {stage.name}: complete, kept")
            continue
        progress(f"[{k}/{len(work)}] {stage.name}: running (log {stage.log})")
        seconds = run_stage(stage)
        if not stage.done():
            raise ReproduceError(f"stage '{stage.name}' ended without completing; see {stage.log}")
        # Re-read first: another reproduce over the same directory (another task) may have added stages.
        timing = _read_timing(timing_path)
        timing[stage.name] = timing.get(stage.name, 0.0) + seconds
        timing_path.parent.mkdir(parents=True, exist_ok=True)
        timing_path.write_text(json.dumps(timing, indent=1) + "\n")
        progress(f"[{k}/{len(work)}] {stage.name}: done in {seconds / 60:.1f} min")
    summary = write_report(plan, timing) if "report" in stages else {}
    if summary:
        progress(f"report: {plan.out / 'results.md'}")
    return summary


def _task_names() -> list[str]:
    """Every task, in the tasks table's order (imported here: it loads Drake)."""
    from biact_drake.tasks import TASKS

    return list(TASKS)


def _read_timing(path: Path) -> dict[str, float]:
    """Stage name -> wall seconds so far, from ``DIR/logs/stage_seconds.json`` (empty if none yet)."""
    return json.loads(path.read_text()) if path.exists() else {}


def _variant_results(out: Path, task: str) -> dict[str, list[dict]]:
    """variant -> the results.json payloads of every evaluated seed of ``task`` under ``out``, by seed."""
    found: dict[str, list[tuple[int, dict]]] = {}
    for variant in VARIANTS:
        prefix = run_name(task, variant, 0).removesuffix("0")  # <task>_<variant>_s
        for path in (out / "eval").glob(f"{prefix}*/results.json"):
            seed = path.parent.name[len(prefix) :]
            if seed.isdigit():
                found.setdefault(variant, []).append((int(seed), json.loads(path.read_text())))
    return {variant: [payload for _, payload in sorted(runs, key=lambda r: r[0])] for variant, runs in found.items()}


def _mean_rates(payloads: list[dict]) -> dict[str, dict[str, float]]:
    """object -> stage -> mean success over the seeds' evaluations."""
    objects = list(payloads[0]["summary"]["success_by_object"])
    stages = list(payloads[0]["summary"]["success"])
    return {
        name: {s: float(np.mean([p["summary"]["success_by_object"][name][s] for p in payloads])) for s in stages}
        for name in objects
    }


def write_report(plan: ReproducePlan, timing: dict) -> dict:
    """results.md (ours beside the paper's, per variant and per run), results_<task>.png, summary.json.

    The report covers every evaluated run under the plan's directory, of every task, so that running
    one task's stages does not drop the other task's results from it."""
    lines = ["# Reproduction results", ""]
    summary = {"out": str(plan.out), "stage_seconds": timing, "tasks": {}}
    for task in _task_names():
        found = _variant_results(plan.out, task)
        if not found:
            continue
        task_summary = {}
        lines += [f"## {task}", ""]
        demonstrations = _describe_demonstrations(plan.out / "data" / task)
        if demonstrations:
            lines += [demonstrations, ""]
        lines += [_describe_execution([p for payloads in found.values() for p in payloads]), ""]
        means = {variant: _mean_rates(payloads) for variant, payloads in found.items()}
        stages = list(next(iter(found.values()))[0]["summary"]["success"])
        header = "| object | " + " | ".join(f"{VARIANT_LABELS[v]} {s}" for v in means for s in stages)
        if task == "pick_place":
            header += " | paper Bi-ACT / w/o force total"
        lines += [header + " |", "|" + "---|" * (1 + len(means) * len(stages) + (task == "pick_place"))]
        for name in next(iter(means.values())):
            cells = [f"{100 * means[v][name][s]:.0f}" for v in means for s in stages]
            if task == "pick_place":
                cells.append("{} / {}".format(*PAPER_TOTAL.get(name, ("–", "–"))))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        if task == "drawer":
            lines += ["", f"The paper: Bi-ACT {PAPER_DRAWER} % at every stage over 5 trials."]
        counts = ", ".join(f"{VARIANT_LABELS[v]} {len(p)}" for v, p in found.items())
        lines += ["", f"Mean over the evaluated training seeds ({counts}). Total success of each run:", ""]
        lines += _per_run_table([p for payloads in found.values() for p in payloads])
        lines += ["", "Each run over all objects:", ""]
        for variant, payloads in found.items():
            runs = []
            for payload in payloads:
                s = payload["summary"]
                runs.append(
                    {
                        "label": payload["meta"].get("label"),
                        "success": s["success"],
                        "total_by_object": {name: rates["total"] for name, rates in s["success_by_object"].items()},
                        "held_steps": s["held_steps"],
                        "undone": s.get("undone"),
                        "max_current_ratio": s["max_current_ratio"],
                        "min_joint_margin_rad": s["min_joint_margin_rad"],
                    }
                )
                rates = "  ".join(f"{stage} {100 * rate:.0f}" for stage, rate in s["success"].items())
                undone = s.get("undone")
                undone = f", {undone['trials']} successes undone before the time cap" if undone else ""
                lines.append(f"- {payload['meta'].get('label')}: {rates} (held steps {s['held_steps']}{undone})")
            task_summary[variant] = {"mean_by_object": means[variant], "runs": runs}
        lines.append("")
        summary["tasks"][task] = task_summary
        _report_figure(means, task).savefig(plan.out / f"results_{task}.png", dpi=100)
    if timing:
        lines += ["## Compute (wall minutes per stage)", ""]
        lines += [f"- {name}: {seconds / 60:.1f}" for name, seconds in timing.items()]
    (plan.out / "results.md").write_text("\n".join(lines) + "\n")
    (plan.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def _per_run_table(payloads: list[dict]) -> list[str]:
    """Object × run table of total success (%): the seeds' spread per object, which the mean hides."""
    labels = [p["meta"].get("label") or f"run {k}" for k, p in enumerate(payloads)]
    lines = ["| object | " + " | ".join(labels) + " |", "|" + "---|" * (1 + len(labels))]
    for name in payloads[0]["summary"]["success_by_object"]:
        cells = [f"{100 * p['summary']['success_by_object'][name]['total']:.0f}" for p in payloads]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    totals = [f"{100 * p['summary']['success']['total']:.0f}" for p in payloads]
    lines.append("| **all** | " + " | ".join(totals) + " |")
    return lines


def _describe_execution(payloads: list[dict]) -> str:
    """How the runs were executed in their evaluations: the mode and when the policy stopped."""
    from biact_drake.autonomy.config import ExecutionConfig
    from biact_drake.core.config import load_config

    ways = set()
    for payload in payloads:
        text = payload["meta"].get("execution_config")
        execution = load_config(ExecutionConfig, data=text) if text else ExecutionConfig()
        stop = execution.stop_after_s
        ways.add(
            f"{execution.mode} mode, "
            + ("the policy running to the time cap" if stop is None else f"the policy stopped at {stop:g} s")
        )
    return "Evaluated in " + " / ".join(sorted(ways)) + "."


def _describe_demonstrations(data: Path) -> str | None:
    """One line on the task's demonstrations (count, objects, the operator's grasp opening), from
    the files; None where there are none to describe (not collected, or not one collection)."""
    from biact_drake.data.describe import describe_episodes
    from biact_drake.data.episodes import OWN_COLOR, EpisodeFormatError, list_episodes

    try:
        described = describe_episodes(list_episodes(data))
    except (FileNotFoundError, ValueError, EpisodeFormatError, OSError):  # none, mixed, unreadable
        return None
    openings = sorted({episode["grasp_opening"] for episode in described["episodes"]})
    painted = sum(episode["object_color"] != OWN_COLOR for episode in described["episodes"])
    spread = max(float(np.hypot(*episode["stand_offset"])) for episode in described["episodes"])
    nudge = max(float(episode["nudge_mm"]) for episode in described["episodes"])
    touch = sorted({float(episode["touch_rate"]) for episode in described["episodes"]} - {0.0})
    count = len(described["episodes"])
    return (
        f"Demonstrations: {count} episode{'s' if count != 1 else ''} in {data} ({', '.join(described['objects'])}), "
        f"grasp opening {' and '.join(openings)}"
        + (f", {painted} with the object painted a random colour" if painted else "")
        + (f", the stand moved up to {1000 * spread:.0f} mm" if spread else "")
        + (f", the object nudged up to {nudge:.0f} mm" if nudge else "")
        + (f", a gentle touch at {' and '.join(f'{t:g}' for t in touch)} rad/s." if touch else ".")
    )


def _report_figure(means: dict, task: str):
    from matplotlib.figure import Figure

    objects = list(next(iter(means.values())))
    fig = Figure(figsize=(max(6, 1.1 * len(objects) + 2), 4), layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / len(means)
    x = np.arange(len(objects))
    for k, (variant, rates) in enumerate(means.items()):
        values = [100 * rates[name]["total"] for name in objects]
        ax.bar(x + (k - (len(means) - 1) / 2) * width, values, width, label=VARIANT_LABELS[variant])
    if task == "pick_place":
        for k, column in enumerate((0, 1)):
            paper = [PAPER_TOTAL.get(name, (np.nan, np.nan))[column] for name in objects]
            ax.plot(
                x + (k - 0.5) * width,
                paper,
                "k_" if column == 0 else "kx",
                markersize=14,
                label=f"paper {('Bi-ACT', 'w/o force')[column]}",
            )
    ax.set_xticks(x, [name.replace("_", "\n") for name in objects])
    ax.set_ylabel("total success (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"{task}: ours (bars) and the paper's (marks)")
    ax.legend(fontsize="small")
    ax.grid(True, axis="y", alpha=0.3)
    return fig
