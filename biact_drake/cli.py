"""The ``biact-drake`` command line. Arguments are parsed here and only here."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from biact_drake.config import JOINT_NAMES, ConfigError, load_station_config
from biact_drake.episodes import EpisodeFormatError
from biact_drake.tasks import TASKS
from biact_drake.teleop import SCENARIOS


def _print_json(result: dict) -> None:
    print(json.dumps(result))


def _format_vector(values) -> str:
    return "  ".join(f"{name}={value:+.4f}" for name, value in zip(JOINT_NAMES, values, strict=True))


def cmd_teleop(args: argparse.Namespace) -> int:
    from biact_drake.teleop import run_teleop

    config = load_station_config(args.config)
    meshcat = None
    if args.meshcat or args.html:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        # With --json, stdout carries the JSON object alone.
        print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr if args.json else sys.stdout, flush=True)
    run = run_teleop(args.scenario, config, duration=args.duration, meshcat=meshcat, record_html=bool(args.html))
    summary = run.summary()
    if args.html:
        Path(args.html).write_text(meshcat.StaticHtml())
        summary["html"] = str(args.html)
    if args.json:
        _print_json(summary)
        return 0
    print(
        f"scenario {summary['scenario']}: {summary['sim_seconds']:.2f} s simulated in "
        f"{summary['wall_seconds']:.2f} s ({summary['real_time_factor']:.2f}x real time)"
    )
    print(f"  tracking RMS θ_l − θ_f [rad]      {_format_vector(summary['tracking_rms_rad'])}")
    print(f"  leader vs target RMS [rad]        {_format_vector(summary['leader_target_rms_rad'])}")
    print(f"  settled mean τ̂_l + τ̂_f [N·m]     {_format_vector(summary['force_sum_mean_nm'])}")
    print(f"  RMS τ_hand + τ_contact [N·m]      {_format_vector(summary['true_force_sum_rms_nm'])}")
    print(f"  mean contact torque [N·m]         {_format_vector(summary['contact_torque_mean_nm'])}")
    print(f"  peak current / limit              {summary['max_current_ratio']:.3f}")
    if args.html:
        print(f"  replay saved to {args.html}")
    if args.meshcat and sys.stdin.isatty():
        input("Meshcat stays up until you press Enter... ")
    return 0


def cmd_bench_station(args: argparse.Namespace) -> int:
    from biact_drake.bench import bench_station

    result = bench_station(load_station_config(args.config), duration=args.duration)
    if args.json:
        _print_json(result)
    else:
        print(f"bare plant     {result['plant_step_us']:8.1f} µs/step")
        print(f"full diagram   {result['diagram_step_us']:8.1f} µs/step")
        print(f"ratio          {result['ratio']:8.2f}")
        print(f"real time      {result['real_time_factor']:8.2f}x")
    return 0


def _parse_image_size(text: str) -> tuple[int, int]:
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW (e.g. 96x128), got {text!r}") from None
    if height <= 0 or width <= 0:
        raise argparse.ArgumentTypeError(f"image sizes must be positive, got {text!r}")
    return height, width


def _cameras(size: tuple[int, int] | None):
    """The cameras for an ``HxW`` option: CameraConfig's defaults, at that size if one was given."""
    from biact_drake.config import CameraConfig

    return CameraConfig() if size is None else CameraConfig(height=size[0], width=size[1])


def cmd_record(args: argparse.Namespace) -> int:
    from biact_drake.config import RecorderConfig
    from biact_drake.episodes import write_episode
    from biact_drake.recorder import record_teleop

    config = load_station_config(args.config)
    cameras = _cameras(args.image_size)
    recorder = (
        RecorderConfig() if args.force_cutoff is None else RecorderConfig(force_filter_cutoff_hz=args.force_cutoff)
    )
    episode = record_teleop(
        args.scenario,
        config,
        cameras=cameras,
        recorder=recorder,
        duration=args.duration,
    )
    path = write_episode(args.out, episode)
    result = {"episode": str(path), "task": episode.attrs["task"], "steps": len(episode)}
    if args.json:
        _print_json(result)
    else:
        print(
            f"wrote {path}: {result['task']}, {len(episode)} steps at {recorder.record_rate_hz:g} Hz, {cameras.height}x{cameras.width}"
        )
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from biact_drake.episodes import read_episode
    from biact_drake.replay import describe, replay_in_meshcat, write_camera_video

    episode = read_episode(args.episode, images=args.mp4 is not None)
    summary = describe(episode)
    log = sys.stderr if args.json else sys.stdout
    if args.mp4:
        summary["mp4"] = str(write_camera_video(episode, args.mp4))
    meshcat = None
    if args.meshcat or args.html:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        print(f"Meshcat: {meshcat.web_url()}", file=log, flush=True)
        replay_in_meshcat(episode, meshcat)
    if args.html:
        Path(args.html).write_text(meshcat.StaticHtml())
        summary["html"] = str(args.html)
    if args.json:
        _print_json(summary)
    else:
        print(
            f"{args.episode}: task {summary['task']}, object {summary['object']}, {summary['steps']} steps "
            f"({summary['seconds']:.2f} s at {summary['record_rate_hz']:g} Hz)"
        )
        for key in ("mp4", "html"):
            if key in summary:
                print(f"  {key} saved to {summary[key]}")
    if args.meshcat and sys.stdin.isatty():
        input("Meshcat stays up until you press Enter... ")
    return 0


def cmd_bench_record(args: argparse.Namespace) -> int:
    from biact_drake.recorder import bench_record

    config = load_station_config(args.config)
    result = bench_record(config, duration=args.duration)
    if args.workers > 0:
        from biact_drake.collect import bench_collect

        result.update(bench_collect(config, workers=args.workers, episodes=args.collect_episodes))
    if args.json:
        _print_json(result)
    else:
        print(f"without cameras      {result['real_time_factor_without_cameras']:6.2f}x real time")
        for size, factor in result["real_time_factor"].items():
            print(
                f"two cameras {size:>9} {factor:6.2f}x real time  "
                f"({result['camera_pair_ms'][size]:.1f} ms per record step for the images)"
            )
        for workers, rate in result.get("episodes_per_minute", {}).items():
            print(
                f"collection, {workers} worker(s): {rate:5.2f} pick-and-place episodes per minute at {result['image_size']}"
            )
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    import time

    from tqdm import tqdm

    from biact_drake.collect import collect, plan_collection, summarize
    from biact_drake.config import RecorderConfig

    config = load_station_config(args.config)
    cameras = _cameras(args.camera_size)
    from biact_drake.tasks.drawer import DEFAULT_OBJECT
    from biact_drake.tasks.objects import TRAINED_OBJECTS

    default_objects = DEFAULT_OBJECT if args.task == "drawer" else ",".join(TRAINED_OBJECTS)
    objects = [name.strip() for name in (args.objects or default_objects).split(",") if name.strip()]
    try:
        jobs = plan_collection(args.task, objects, args.episodes, args.out, args.seed)
    except ValueError as error:
        print(f"biact-drake collect: {error}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    summaries = []
    with tqdm(total=len(jobs), desc=f"{args.task} episodes", unit="ep", file=sys.stderr) as progress:
        for summary in collect(jobs, config, cameras, RecorderConfig(), workers=args.workers):
            summaries.append(summary)
            progress.set_postfix_str(f"{summary.object_name} {'new' if summary.new else 'kept'}")
            progress.update()
    result = summarize(sorted(summaries, key=lambda s: s.index), time.perf_counter() - start)
    result["out"] = str(args.out)
    if args.json:
        _print_json(result)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="biact-drake", description="A simulated Bi-ACT lab in Drake.")
    subparsers = parser.add_subparsers(dest="command", required=True)

    teleop = subparsers.add_parser("teleop", help="run one bilateral teleoperation demonstration")
    teleop.add_argument("--scenario", choices=SCENARIOS, default="free")
    teleop.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    teleop.add_argument("--config", type=Path, default=None, help="station config YAML (default: built-in)")
    teleop.add_argument("--meshcat", action="store_true", help="show the run in Meshcat (prints the URL)")
    teleop.add_argument("--html", type=Path, default=None, help="save a self-contained Meshcat replay here")
    teleop.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    teleop.set_defaults(func=cmd_teleop)

    record = subparsers.add_parser("record", help="record one teleoperation demonstration as an episode file")
    record.add_argument("--scenario", choices=SCENARIOS, default="free")
    record.add_argument("--out", type=Path, required=True, help="episode file to write (.hdf5)")
    record.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    record.add_argument(
        "--image-size", type=_parse_image_size, default=None, help="camera HxW (default: CameraConfig's 360x640)"
    )
    record.add_argument(
        "--force-cutoff",
        type=float,
        default=None,
        help="low-pass cutoff on the recorded τ, Hz (0: raw; default: RecorderConfig's 25)",
    )
    record.add_argument("--config", type=Path, default=None, help="station config YAML (default: built-in)")
    record.add_argument("--json", action="store_true")
    record.set_defaults(func=cmd_record)

    collect = subparsers.add_parser("collect", help="record scripted demonstrations of a task (resumable)")
    collect.add_argument("--task", choices=TASKS, default="pick_place")
    collect.add_argument(
        "--objects", default=None, help="comma-separated object names (default: softball,foam_ball; drawer: foam_ball)"
    )
    collect.add_argument("--episodes", type=int, default=50)
    collect.add_argument("--out", type=Path, required=True, help="directory of episode files")
    collect.add_argument("--workers", type=int, default=1, help="worker processes")
    collect.add_argument(
        "--camera-size", type=_parse_image_size, default=None, help="camera HxW (default: CameraConfig's 360x640)"
    )
    collect.add_argument("--seed", type=int, default=0)
    collect.add_argument("--config", type=Path, default=None, help="station config YAML (default: built-in)")
    collect.add_argument("--json", action="store_true")
    collect.set_defaults(func=cmd_collect)

    replay = subparsers.add_parser("replay", help="replay an episode: Meshcat animation and/or camera video")
    replay.add_argument("episode", type=Path)
    replay.add_argument("--mp4", type=Path, default=None, help="write both camera streams side by side here")
    replay.add_argument("--meshcat", action="store_true", help="show the motion in Meshcat (prints the URL)")
    replay.add_argument("--html", type=Path, default=None, help="save a self-contained Meshcat replay here")
    replay.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    replay.set_defaults(func=cmd_replay)

    bench = subparsers.add_parser("bench", help="benchmarks that print measured figures")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    station = bench_sub.add_parser("station", help="teleoperation diagram vs bare plant, per step")
    station.add_argument("--duration", type=float, default=4.0)
    station.add_argument("--config", type=Path, default=None)
    station.add_argument("--json", action="store_true")
    station.set_defaults(func=cmd_bench_station)
    record_bench = bench_sub.add_parser("record", help="real-time factor of recording with both cameras at 100 Hz")
    record_bench.add_argument("--duration", type=float, default=2.0, help="simulated seconds per image size")
    record_bench.add_argument("--config", type=Path, default=None)
    record_bench.add_argument(
        "--workers", type=int, default=2, help="also time collection with N workers vs 1 (0: skip)"
    )
    record_bench.add_argument("--collect-episodes", type=int, default=2, help="episodes per collection timing")
    record_bench.add_argument("--json", action="store_true")
    record_bench.set_defaults(func=cmd_bench_record)

    _add_policy_commands(subparsers, bench_sub)
    return parser


def _add_policy_commands(subparsers, bench_sub) -> None:
    from biact_drake.policy.cli import add_bench_policy_parser, add_train_parser  # imports no torch

    add_train_parser(subparsers)
    add_bench_policy_parser(bench_sub)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args) or 0
    except ConfigError as error:
        print(f"biact-drake: bad configuration: {error}", file=sys.stderr)
        return 2
    except EpisodeFormatError as error:
        print(f"biact-drake: bad episode file: {error}", file=sys.stderr)
        return 2
    except FileNotFoundError as error:
        print(f"biact-drake: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
