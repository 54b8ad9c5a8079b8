"""The ``biact-drake`` command line. Arguments are parsed here and only here."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from biact_drake.config import JOINT_NAMES, ConfigError, load_station_config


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="biact-drake", description="A simulated Bi-ACT lab in Drake.")
    subparsers = parser.add_subparsers(dest="command", required=True)

    teleop = subparsers.add_parser("teleop", help="run one bilateral teleoperation demonstration")
    teleop.add_argument("--scenario", choices=("free", "contact"), default="free")
    teleop.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    teleop.add_argument("--config", type=Path, default=None, help="station config YAML (default: built-in)")
    teleop.add_argument("--meshcat", action="store_true", help="show the run in Meshcat (prints the URL)")
    teleop.add_argument("--html", type=Path, default=None, help="save a self-contained Meshcat replay here")
    teleop.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    teleop.set_defaults(func=cmd_teleop)

    bench = subparsers.add_parser("bench", help="benchmarks that print measured figures")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    station = bench_sub.add_parser("station", help="teleoperation diagram vs bare plant, per step")
    station.add_argument("--duration", type=float, default=4.0)
    station.add_argument("--config", type=Path, default=None)
    station.add_argument("--json", action="store_true")
    station.set_defaults(func=cmd_bench_station)

    _add_policy_commands(subparsers, bench_sub)
    return parser


def _add_policy_commands(subparsers, bench_sub) -> None:
    try:
        from biact_drake.policy.cli import add_bench_policy_parser, add_train_parser
    except ImportError:  # the policy package is optional at this stage of the project
        return
    add_train_parser(subparsers)
    add_bench_policy_parser(bench_sub)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args) or 0
    except ConfigError as error:
        print(f"biact-drake: bad configuration: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    sys.exit(main())
