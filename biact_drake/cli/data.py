"""Commands of the data: ``collect`` and ``export-lerobot``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from biact_drake.cli.common import (
    add_grasp_opening,
    add_job_arguments,
    add_nudge,
    add_object_colors,
    add_stand_spread,
    add_touch_rate,
    cameras_of_size,
    parse_image_size,
    print_json,
)
from biact_drake.station.config import load_station_config
from biact_drake.tasks import TASKS


def cmd_collect(args: argparse.Namespace) -> int:
    import time

    from tqdm import tqdm

    from biact_drake.data.collect import collect, plan_collection, summarize
    from biact_drake.data.config import RecorderConfig

    config = load_station_config(args.config)
    cameras = cameras_of_size(args.camera_size)
    from biact_drake.tasks import get_task

    task = get_task(args.task)
    objects = list(task.default_objects) if args.objects is None else task.objects_to_evaluate(args.objects)
    try:
        jobs = plan_collection(
            args.task,
            objects,
            args.episodes,
            args.out,
            args.seed,
            args.grasp_opening,
            args.object_colors,
            args.stand_spread,
            args.nudge,
            args.touch_rate,
        )
    except ValueError as error:
        print(f"biact-drake collect: {error}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    summaries = []
    with tqdm(total=len(jobs), desc=f"{args.task} episodes", unit="ep", file=sys.stderr) as progress:
        for summary in collect(jobs, config, cameras, RecorderConfig(), workers=args.workers, ray=args.ray):
            summaries.append(summary)
            progress.set_postfix_str(f"{summary.object_name} {'new' if summary.new else 'kept'}")
            progress.update()
    result = summarize(sorted(summaries, key=lambda s: s.index), time.perf_counter() - start)
    result["out"] = str(args.out)
    if args.json:
        print_json(result)
        return 0
    d = result["duration_s"]
    print(f"{result['episodes']} episodes ({result['new_episodes']} new) in {args.out}: {result['steps']} steps")
    print(f"  durations {d['min']:.2f}-{d['max']:.2f} s (mean {d['mean']:.2f} s)")
    print("  success " + "  ".join(f"{stage} {rate:.0%}" for stage, rate in result["success"].items()))
    for name, rates in result["success_by_object"].items():
        print(f"    {name:18s} " + "  ".join(f"{stage} {rate:.0%}" for stage, rate in rates.items()))
    if result["episodes_per_minute"]:
        print(f"  {result['episodes_per_minute']:.1f} new episodes per minute with {args.workers} worker(s)")
    return 0


def cmd_export_lerobot(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from biact_drake.data.lerobot import check_export, export_lerobot

    paths, _ = check_export(args.episode_dir, args.out_dir, args.codec)  # bad input: one line, before the bar
    with tqdm(total=len(paths), desc="export", unit="ep", file=sys.stderr) as progress:

        def step(name: str) -> None:
            progress.set_postfix_str(name)
            progress.update()

        summary = export_lerobot(
            args.episode_dir, args.out_dir, repo_id=args.repo_id, task=args.task_text, codec=args.codec, progress=step
        )
    if args.json:
        print_json(summary)
        return 0
    print(
        f"wrote {summary['out']}: a LeRobot {summary['layout']} dataset, {summary['episodes']} episodes, "
        f"{summary['frames']} frames at {summary['fps']} Hz, {len(summary['tasks'])} task(s), videos {summary['codec']}"
    )
    print(
        f"  check it: lerobot-doctor {summary['out']}; push it: hf upload NAME {summary['out']} . --repo-type dataset"
    )
    return 0


def add_parsers(subparsers) -> None:
    collect = subparsers.add_parser("collect", help="record scripted demonstrations of a task (resumable)")
    collect.add_argument("--task", choices=TASKS, default="pick_place")
    collect.add_argument(
        "--objects",
        default=None,
        help="comma-separated object names (default: softball,foam_ball; drawer: foam_ball; "
        "grip_by_feel: ball_very_soft,ball_rigid)",
    )
    collect.add_argument("--episodes", type=int, default=50)
    collect.add_argument("--out", type=Path, required=True, help="directory of episode files")
    add_job_arguments(collect)
    collect.add_argument(
        "--camera-size", type=parse_image_size, default=None, help="camera HxW (default: CameraConfig's 360x640)"
    )
    collect.add_argument("--seed", type=int, default=0)
    add_grasp_opening(collect)
    add_object_colors(collect)
    add_stand_spread(collect)
    add_nudge(collect)
    add_touch_rate(collect)
    collect.add_argument("--config", type=Path, default=None, help="station config YAML (default: built-in)")
    collect.add_argument("--json", action="store_true")
    collect.set_defaults(func=cmd_collect)

    export = subparsers.add_parser(
        "export-lerobot", help="write episode files as a LeRobot v3.0 dataset (parquet tables, mp4 videos)"
    )
    export.add_argument("episode_dir", type=Path, help="a directory of episode files (one collection)")
    export.add_argument("out_dir", type=Path, help="the dataset to write (must not exist)")
    export.add_argument("--repo-id", default=None, help="the Hub name it is meant for (in the dataset card)")
    export.add_argument(
        "--task-text", default=None, help="every episode's task text (default: its task and object, in words)"
    )
    export.add_argument(
        "--codec", choices=("h264", "av1"), default="h264", help="video codec (default: h264, 4:4:4, CRF 12)"
    )
    export.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    export.set_defaults(func=cmd_export_lerobot)
