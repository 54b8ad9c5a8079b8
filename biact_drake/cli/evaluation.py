"""Commands of evaluation: ``eval``, ``run``, ``sweep``, ``select`` and ``reproduce``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from biact_drake.cli.common import (
    add_backend,
    add_execution_arguments,
    add_grasp_opening,
    add_job_arguments,
    add_nudge,
    add_object_color,
    add_object_colors,
    add_stand_spread,
    add_stop_after,
    add_threads,
    add_touch_rate,
    csv_list,
    execution_config,
    format_vector,
    open_meshcat,
    perturbation_config,
    print_json,
    save_html,
    threads,
    wait_for_meshcat,
)
from biact_drake.core.errors import UserError
from biact_drake.station.config import load_station_config
from biact_drake.tasks import TASKS


def sweep_factors() -> list[str]:
    from biact_drake.evaluation.sweep import FACTORS

    return list(FACTORS)


def eval_setup_and_jobs(args: argparse.Namespace, record_dir: Path | None = None):
    """The EvalSetup and trial jobs of the flags ``eval``, ``sweep`` and ``select`` share."""
    from biact_drake import evaluation as ev
    from biact_drake.evaluation.planning import DEFAULT_TRIALS, plan_evaluation, training_seeds

    if args.policy is None or args.task is None:
        raise ev.EvaluationError(f"{args.command} needs --policy and --task")
    setup = ev.EvalSetup(
        policy=str(args.policy),
        task=args.task,
        config=load_station_config(args.config),
        execution=execution_config(args),
        record_dir=record_dir,
        time_cap=args.time_cap,
        perturbation=perturbation_config(args),
        threads=threads(args),
        backend=args.backend,
    )
    ev.check_setup(setup)
    # A missing, foreign or other-task checkpoint fails here, once (the oracle loads nothing).
    seeds = [] if setup.is_replay else training_seeds(ev.load_policy(setup))
    jobs = plan_evaluation(
        setup.policy,
        args.task,
        objects=args.objects,
        trials=args.trials,
        seed=args.seed,
        training_seeds=seeds,
        default_trials=DEFAULT_TRIALS[args.command],
    )
    return setup, jobs


def cmd_eval(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from biact_drake import evaluation as ev

    if args.compare:
        if args.json:
            print_json(ev.compare_results(args.compare))
        else:
            print(ev.compare_table(args.compare))
        return 0
    if args.policy is None or args.task is None:
        raise ev.EvaluationError("eval needs --policy and --task (or --compare DIR_A DIR_B)")
    setup, jobs = eval_setup_and_jobs(args, Path(args.out) / ev.RECORDED_TRIALS if args.record else None)
    with tqdm(total=len(jobs), desc=f"{args.task} trials", unit="trial", file=sys.stderr) as progress:

        def on_result(result, new):
            progress.set_postfix_str(
                f"{result.object_name} {'ok' if result.total else 'failed'}{'' if new else ' kept'}"
            )
            progress.update()

        results, wall = ev.run_evaluation(
            setup, jobs, args.out, workers=args.workers, ray=args.ray, resume=args.resume, on_result=on_result
        )
    summary = ev.summarize_trials(results, wall)
    paths = ev.write_results(
        args.out, results, summary, ev.run_meta(setup, label=args.label, seed=None if setup.is_replay else args.seed)
    )
    summary["out"] = {kind: str(path) for kind, path in paths.items()}
    if args.json:
        print_json(summary)
        return 0
    print(ev.results_table(summary, title=args.label or str(args.policy)))
    print(
        f"{summary['trials']} trials in {summary['wall_seconds']:.0f} s; held steps {summary['held_steps']}, "
        f"peak current {summary['max_current_ratio']:.2f} of the limit, "
        f"smallest joint margin {summary['min_joint_margin_rad']:.3f} rad"
    )
    if "tracking_rms_rad" in summary:
        print("  follower vs demonstration, RMS [rad]  " + format_vector(summary["tracking_rms_rad"]["mean"]))
    print(f"results in {args.out}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from biact_drake import evaluation as ev

    policy_path = args.policy or ev.shipped_policy(args.task)
    setup = ev.EvalSetup(
        policy=str(policy_path),
        task=args.task,
        config=load_station_config(args.config),
        execution=execution_config(args, policy_path),
        time_cap=args.time_cap,
        perturbation=perturbation_config(args),
        backend=args.backend,
    )
    ev.check_setup(setup)
    meshcat = open_meshcat(args)
    from biact_drake.tasks import get_task

    (name,) = get_task(args.task).objects_to_evaluate(args.object or get_task(args.task).default_objects[0])
    (job,) = ev.plan_trials(args.task, [name], 1, args.seed)
    result = ev.run_trial(setup, job, meshcat=meshcat)
    summary = {
        "policy": str(policy_path),
        "task": args.task,
        "object": name,
        "seed": job.seed,
        "stages": result.stages,
        "duration_s": result.duration_s,
        "held_steps": result.held_steps,
        "max_current_ratio": result.max_current_ratio,
        "done_s": result.done_s,
        "wall_seconds": result.wall_seconds,
    }
    save_html(args, meshcat, summary)
    if args.json:
        print_json(summary)
    else:
        print(
            f"{name} ({args.task}, seed {job.seed}), {result.duration_s:.1f} s: "
            + "  ".join(f"{stage} {'ok' if ok else 'FAILED'}" for stage, ok in result.stages.items())
        )
        print(f"  held steps {result.held_steps}, peak current {result.max_current_ratio:.2f} of the limit")
        if result.done_s is not None:
            print(f"  the policy declared the task done and stopped itself at {result.done_s:.2f} s")
        if args.html:
            print(f"  replay saved to {args.html}")
    wait_for_meshcat(args)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from biact_drake.evaluation.sweep import parse_vary, run_sweep

    name, values = parse_vary(args.vary)
    setup, jobs = eval_setup_and_jobs(args)
    with tqdm(total=len(jobs) * len(values), desc=f"sweep {name}", unit="trial", file=sys.stderr) as progress:
        sweep = run_sweep(
            setup,
            jobs,
            name,
            values,
            args.out,
            workers=args.workers,
            ray=args.ray,
            resume=args.resume,
            record=args.record,
            on_result=lambda result, new: progress.update(),
            until_below=args.until_below,
            seed=None if setup.is_replay else args.seed,  # the oracle runs the episodes' own seeds
        )
    if args.json:
        print_json(sweep)
    else:
        print((Path(args.out) / "sweep.md").read_text())
        print(f"sweep in {args.out} (sweep.json, sweep.csv, sweep.md, sweep.png)")
    return 0


def cmd_select(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from biact_drake.evaluation.selection import SELECTION_SEED, candidate_checkpoints, select_checkpoint
    from biact_drake.policy.checkpoint import load_checkpoint

    candidates = candidate_checkpoints(args.candidates)
    if args.seed is None:
        args.seed = SELECTION_SEED

    def setup_and_jobs(path: Path):
        one = argparse.Namespace(**{**vars(args), "policy": str(path)})
        if args.objects is None:  # the trained objects: selecting on an unseen one would unsee it
            one.objects = ",".join((load_checkpoint(path).data or {}).get("objects") or [])
            if not one.objects:
                raise UserError(f"{path} records no training objects: pass --objects")
        return eval_setup_and_jobs(one)

    with tqdm(desc="select", unit="trial", file=sys.stderr) as progress:
        selection = select_checkpoint(
            candidates,
            setup_and_jobs,
            args.out,
            seed=args.seed,
            workers=args.workers,
            ray=args.ray,
            resume=args.resume,
            on_result=lambda result, new: progress.update(),
        )
    if args.json:
        print_json(selection)
    else:
        print((Path(args.out) / "selection.md").read_text())
        print(f"selected {selection['selected']} (ranking in {Path(args.out) / 'selection.json'})")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from biact_drake.evaluation.reproduce import STAGES, ReproducePlan, reproduce

    tasks = tuple(TASKS) if args.task == "all" else (args.task,)
    try:
        seeds = tuple(int(s) for s in csv_list(args.seeds))
    except ValueError:
        raise UserError(f"--seeds must be comma-separated integers, got {args.seeds!r}") from None
    trials = {"pick_place": args.trials, "drawer": args.drawer_trials, "grip_by_feel": args.trials}
    objects = {"pick_place": csv_list(args.objects)} if args.objects else None
    plan = ReproducePlan(
        out=args.out,
        tasks=tasks,
        variants=tuple(csv_list(args.variants)),
        seeds=seeds,
        drawer_variants=tuple(csv_list(args.drawer_variants)),
        config=args.config,
        episodes=args.episodes,
        grasp_opening=args.grasp_opening,
        object_colors=args.object_colors,
        stand_spread=args.stand_spread,
        nudge_mm=args.nudge,
        touch_rate=args.touch_rate,
        trials=trials,
        objects=objects,
        steps=args.steps,
        checkpoint=args.checkpoint,
        mode=args.mode,
        stop_after=args.stop_after,
        workers=args.workers,
        time_cap=args.time_cap,
    )
    stages = csv_list(args.stages) if args.stages else STAGES
    log = sys.stderr if args.json else sys.stdout
    summary = reproduce(plan, stages=stages, progress=lambda line: print(line, file=log, flush=True))
    if args.json:
        print_json(summary)
    return 0


def add_parsers(subparsers) -> None:
    evaluate = subparsers.add_parser(
        "eval", help="evaluate a policy (or replay demonstrations) trial by trial, judged stage by stage"
    )
    evaluate.add_argument("--policy", default=None, help="a checkpoint (.pt), or replay:EPISODE_DIR (the oracle)")
    evaluate.add_argument("--task", choices=TASKS, default=None)
    evaluate.add_argument(
        "--objects", default=None, help="all | comma-separated names (default: all nine; drawer: foam_ball)"
    )
    evaluate.add_argument(
        "--trials",
        type=int,
        default=None,
        help="trials per object (default: the paper's, 10; the drawer 5; the oracle: every episode)",
    )
    evaluate.add_argument("--seed", type=int, default=0, help="evaluation seed set (0-9999)")
    add_execution_arguments(evaluate)
    add_backend(evaluate)
    add_object_color(evaluate)
    add_job_arguments(evaluate)
    add_threads(evaluate)
    evaluate.add_argument("--out", type=Path, default=Path("eval_results"), help="directory for the results")
    evaluate.add_argument("--record", action="store_true", help="also write every trial as an episode file")
    evaluate.add_argument(
        "--resume", action="store_true", help="keep the trials already in OUT/trials.jsonl, run the rest"
    )
    evaluate.add_argument(
        "--time-cap", type=float, default=None, help="seconds per trial (default: 1.5 × the longest demonstration)"
    )
    evaluate.add_argument("--label", default=None, help="a name for this run in tables and plots")
    evaluate.add_argument("--config", type=Path, default=None, help="station config YAML (default: built-in)")
    evaluate.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    evaluate.add_argument(
        "--compare", nargs="+", type=Path, default=None, metavar="DIR", help="print results side by side"
    )
    evaluate.set_defaults(func=cmd_eval)

    run = subparsers.add_parser("run", help="one autonomous trial of a policy, live in Meshcat")
    run.add_argument("--policy", default=None, help="a checkpoint (default: the shipped Bi-ACT policy of the task)")
    run.add_argument("--task", choices=TASKS, default="pick_place")
    run.add_argument("--object", default=None, help="the object (default: the task's first trained object)")
    run.add_argument("--seed", type=int, default=0, help="evaluation seed set (0-9999): the object's pose")
    run.add_argument("--time-cap", type=float, default=None, help="seconds (default: 1.5 × the longest demonstration)")
    add_execution_arguments(run)
    add_backend(run)
    add_object_color(run)
    run.add_argument("--meshcat", action="store_true", help="show the trial in Meshcat (prints the URL)")
    run.add_argument("--html", type=Path, default=None, help="save a self-contained Meshcat replay here")
    run.add_argument("--config", type=Path, default=None, help="station config YAML (default: built-in)")
    run.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    run.set_defaults(func=cmd_run)

    sweep = subparsers.add_parser("sweep", help="success per stage against the values of one robustness factor")
    sweep.add_argument("--policy", default=None, help="a checkpoint (.pt), or replay:EPISODE_DIR (the oracle)")
    sweep.add_argument("--task", choices=TASKS, default=None)
    sweep.add_argument("--objects", default=None, help="all | comma-separated names (default: all nine)")
    sweep.add_argument(
        "--trials", type=int, default=None, help="trials per object and value (default: 3; the oracle: every episode)"
    )
    sweep.add_argument("--seed", type=int, default=0, help="evaluation seed set (0-9999)")
    sweep.add_argument("--vary", required=True, help="NAME=v1,v2,...: " + ", ".join(sweep_factors()))
    add_execution_arguments(sweep)
    add_backend(sweep)
    add_object_color(sweep)
    add_job_arguments(sweep)
    add_threads(sweep)
    sweep.add_argument("--out", type=Path, default=Path("sweep_results"))
    sweep.add_argument("--resume", action="store_true", help="keep finished trials of each value")
    sweep.add_argument(
        "--until-below",
        type=float,
        default=None,
        metavar="RATE",
        help="stop after the first value whose total success is below RATE (its breaking point); "
        "give the values from the mildest out",
    )
    sweep.add_argument(
        "--record", action="store_true", help="also write every trial as an episode file (OUT/NAME_VALUE/trials/)"
    )
    sweep.add_argument("--time-cap", type=float, default=None, help="seconds per trial (default: per task)")
    sweep.add_argument("--config", type=Path, default=None, help="station config YAML (default: built-in)")
    sweep.add_argument("--json", action="store_true")
    sweep.set_defaults(func=cmd_sweep)

    select = subparsers.add_parser(
        "select",
        help="choose a run's checkpoint by closed-loop success on the trained objects (not by validation loss)",
    )
    select.add_argument(
        "candidates",
        nargs="+",
        type=Path,
        help="checkpoints, or run directories (RUN/snapshots/step_*.pt, RUN/best.pt)",
    )
    select.add_argument("--task", choices=TASKS, required=True)
    select.add_argument("--objects", default=None, help="comma-separated names (default: the policy's trained objects)")
    select.add_argument(
        "--trials", type=int, default=None, help="trials per object and candidate (default: the task's, 10; drawer 5)"
    )
    select.add_argument(
        "--seed",
        type=int,
        default=None,
        help="evaluation seed set (default: 1, so that selection never sees the trials eval reports at seed set 0)",
    )
    add_execution_arguments(select)
    add_backend(select)
    add_job_arguments(select)
    add_threads(select)
    select.add_argument("--out", type=Path, default=Path("select_results"))
    select.add_argument("--resume", action="store_true", help="keep finished trials of each candidate")
    select.add_argument("--time-cap", type=float, default=None, help="seconds per trial (default: per task)")
    select.add_argument("--config", type=Path, default=None, help="station config YAML (default: built-in)")
    select.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    select.set_defaults(func=cmd_select)

    repro = subparsers.add_parser(
        "reproduce", help="the paper's experiments end to end: collect, train, evaluate, report (resumable)"
    )
    repro.add_argument(
        "--out", type=Path, required=True, help="directory for everything (keep it outside the checkout)"
    )
    repro.add_argument("--task", choices=(*TASKS, "all"), default="all")
    repro.add_argument("--variants", default="bi_act,no_force", help="pick-and-place variants (default: both)")
    repro.add_argument("--drawer-variants", default="bi_act", help="drawer variants (default: bi_act, as the paper)")
    repro.add_argument("--seeds", default="0,1", help="training seeds per pick-and-place variant (default: 0,1)")
    repro.add_argument("--config", default="cpu", help="policy config: cpu | paper | a YAML file (default: cpu)")
    repro.add_argument("--episodes", type=int, default=50, help="demonstrations per task (default: 50)")
    add_grasp_opening(repro)
    add_object_colors(repro)
    add_stand_spread(repro)
    add_nudge(repro)
    add_touch_rate(repro)
    repro.add_argument(
        "--trials", type=int, default=10, help="pick-and-place (and grip_by_feel) trials per object (default: 10)"
    )
    repro.add_argument("--drawer-trials", type=int, default=5, help="drawer trials (default: 5)")
    repro.add_argument("--objects", default=None, help="pick-and-place objects evaluated (default: all nine)")
    repro.add_argument("--steps", type=int, default=None, help="training steps (default: the config's)")
    repro.add_argument("--checkpoint", choices=("best", "last"), default="best", help="which checkpoint to evaluate")
    repro.add_argument("--mode", choices=("chunk", "ensemble"), default="chunk", help="execution in evaluation")
    add_stop_after(repro)
    repro.add_argument("--workers", type=int, default=2, help="worker processes for collection and evaluation")
    repro.add_argument("--time-cap", type=float, default=None, help="seconds per trial (default: per task)")
    repro.add_argument("--stages", default=None, help="run only these stages (collect,train,eval,report)")
    repro.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    repro.set_defaults(func=cmd_reproduce)
