"""What the command groups share: JSON output, Meshcat, and the flags several commands take.

The command line parses and prints; the logic lives in its layer. Every bad value is one line
naming the flag (exit 2), never a traceback or argparse's whole usage block.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from biact_drake.core.config import JOINT_NAMES
from biact_drake.core.errors import UserError
from biact_drake.data.collect import OBJECT_COLORINGS
from biact_drake.tasks.pick_place import GRASP_OPENINGS


class OneLineErrorParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line naming the command, the flag, the bad value and
    the choices (argparse's own, e.g. ``argument --mode: invalid choice: 'fast' (choose from chunk,
    ensemble)``), with exit status 2, like every other bad value, not the whole usage block."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message}\n")


# Where print_json writes: stdout, which under --json nothing else may write to (json_output).
_json_stream = None


def print_json(result: dict) -> None:
    """The one JSON object of a ``--json`` command, alone on stdout."""
    print(json.dumps(result), file=_json_stream or sys.stdout, flush=True)


@contextlib.contextmanager
def json_output(enabled: bool):
    """Under ``--json``, stdout carries one JSON object and nothing else: whatever a library prints
    meanwhile (Ray's raylet messages, a progress line) goes to stderr instead."""
    global _json_stream
    if not enabled:
        yield
        return
    _json_stream, sys.stdout = sys.stdout, sys.stderr
    try:
        yield
    finally:
        sys.stdout, _json_stream = _json_stream, None


def format_vector(values) -> str:
    return "  ".join(f"{name}={value:+.4f}" for name, value in zip(JOINT_NAMES, values, strict=True))


def open_meshcat(args: argparse.Namespace):
    """A Meshcat for ``--meshcat`` or ``--html`` (its URL printed; on stderr under ``--json``), else None."""
    if not (args.meshcat or args.html):
        return None
    from pydrake.geometry import Meshcat

    meshcat = Meshcat()
    print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr if args.json else sys.stdout, flush=True)
    return meshcat


def save_html(args: argparse.Namespace, meshcat, summary: dict) -> None:
    """Writes ``--html`` (the recorded Meshcat animation as one self-contained page)."""
    if args.html:
        Path(args.html).write_text(meshcat.StaticHtml())
        summary["html"] = str(args.html)


def wait_for_meshcat(args: argparse.Namespace) -> None:
    if args.meshcat and sys.stdin.isatty():
        input("Meshcat stays up until you press Enter... ")


def parse_image_size(text: str) -> tuple[int, int]:
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW (e.g. 96x128), got {text!r}") from None
    if height <= 0 or width <= 0:
        raise argparse.ArgumentTypeError(f"image sizes must be positive, got {text!r}")
    return height, width


def cameras_of_size(size: tuple[int, int] | None):
    """The cameras for an ``HxW`` option: CameraConfig's defaults, at that size if one was given."""
    from biact_drake.station.config import CameraConfig

    return CameraConfig() if size is None else CameraConfig(height=size[0], width=size[1])


def execution_config(args: argparse.Namespace, policy: str | Path | None = None):
    """The ExecutionConfig of the execution flags; without ``--mode``, the mode ``policy`` (a
    checkpoint, default ``--policy``) records as its evaluated one, else chunk mode."""
    from biact_drake.autonomy.config import ExecutionConfig
    from biact_drake.evaluation.setup import default_mode
    from biact_drake.tasks import get_task

    return ExecutionConfig(
        mode=args.mode or default_mode(policy or getattr(args, "policy", None)),
        hold=args.hold,
        chunk_boundary=args.chunk_boundary,
        execute_steps=args.execute_steps,
        ensemble_rate=args.ensemble_rate,
        force_channel=args.force_channel,
        stop_after_s=get_task(args.task).stop_time(args.stop_after),
        stop_when_done=not args.run_past_done,
        done_after_motion_rad=args.done_after_motion,
    )


def perturbation_config(args: argparse.Namespace):
    """The PerturbationConfig of eval's, sweep's and run's flags (``--object-color``)."""
    from biact_drake.core.config import ConfigError
    from biact_drake.station.config import PerturbationConfig

    text = getattr(args, "object_color", None)
    if text is None:
        return PerturbationConfig()
    try:
        color = [float(value) for value in text.split(",")]
        perturbation = PerturbationConfig(object_color=color)
        perturbation.validate()
    except (ValueError, ConfigError) as error:
        raise UserError(f"--object-color R,G,B: three numbers in [0, 1], got {text!r} ({error})") from None
    return perturbation


def csv_list(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


def add_execution_arguments(parser: argparse.ArgumentParser) -> None:
    from biact_drake.autonomy.config import CHUNK_BOUNDARIES, COMMAND_HOLDS, FORCE_CHANNELS, ExecutionConfig
    from biact_drake.core.config import EXECUTION_MODES

    defaults = ExecutionConfig()
    parser.add_argument(
        "--mode",
        choices=EXECUTION_MODES,
        default=None,
        help="chunk (the paper's: execute each chunk whole) | ensemble (ACT's temporal ensembling). Default: the "
        "mode the checkpoint records as evaluated (ensemble for the shipped policies), else chunk",
    )
    parser.add_argument(
        "--hold", choices=COMMAND_HOLDS, default=defaults.hold, help="between 100 Hz commands (default: foh)"
    )
    parser.add_argument(
        "--execute-steps", type=int, default=defaults.execute_steps, help="chunk mode: commands per query (0: all k)"
    )
    parser.add_argument(
        "--chunk-boundary",
        choices=CHUNK_BOUNDARIES,
        default=defaults.chunk_boundary,
        help="chunk mode, first-order hold: at a chunk's last entry, query the next chunk and ramp on to it (next, "
        "default) or hold the entry one period (hold)",
    )
    parser.add_argument(
        "--ensemble-rate",
        type=float,
        default=defaults.ensemble_rate,
        metavar="M",
        help="ensemble mode: chunks weigh exp(-M·i), i = 0 the oldest (default: ACT's 0.01; 0: all alike; "
        "negative: the newer weigh more)",
    )
    parser.add_argument(
        "--force-channel",
        choices=FORCE_CHANNELS,
        default=defaults.force_channel,
        help="joints whose force channel follows a Bi-ACT policy's τ (default: all)",
    )
    add_stop_after(parser)
    parser.add_argument(
        "--run-past-done",
        action="store_true",
        help="a policy with a done head is not stopped when it predicts the task done (as ACT, which has none)",
    )
    parser.add_argument(
        "--done-after-motion",
        type=float,
        default=defaults.done_after_motion_rad,
        metavar="RAD",
        help="a done head's probability counts only once a follower joint has moved this far from its start "
        f"(default: {defaults.done_after_motion_rad}; 0: from the first step)",
    )


def add_backend(parser: argparse.ArgumentParser) -> None:
    from biact_drake.policy.backends import BACKENDS

    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="auto",
        help="how the network runs: torch (the reference) | onnx (ONNX Runtime, 2-3x faster on a CPU) | "
        "auto (ONNX Runtime where installed; the default)",
    )


def add_object_color(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--object-color",
        default=None,
        metavar="R,G,B",
        help="probe: the object in this colour (0-1 each) in the cameras' images only (default: its own)",
    )


def add_stop_after(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stop-after",
        default=None,
        metavar="SECONDS|demonstration",
        help="stop the policy then and hold its last command until the trial ends; 'demonstration': at the "
        "task's longest demonstration (the upper end of its duration range). Default: to the end",
    )


def add_job_arguments(parser: argparse.ArgumentParser) -> None:
    """Where a command's jobs (episodes, trials) run: --workers and --ray."""
    parser.add_argument("--workers", type=int, default=1, help="worker processes")
    parser.add_argument(
        "--ray",
        default=None,
        metavar="local|auto|ADDRESS",
        help="run the jobs as Ray tasks: local (a cluster on this machine) | auto (the one `ray start` runs) | ADDRESS",
    )


def add_threads(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads per worker (default: 1 with --workers > 1 or --ray, else torch's own, one per core); "
        "give 1 when another job shares the machine",
    )


def threads(args: argparse.Namespace) -> int | None:
    if args.threads is not None and args.threads < 1:
        raise UserError(f"--threads must be >= 1, got {args.threads}")
    return args.threads


def add_grasp_opening(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--grasp-opening",
        choices=GRASP_OPENINGS,
        default="fitted",
        help="how the scripted operator opens the gripper before a grasp: fitted to the object (default) | full",
    )


def add_object_colors(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--object-colors",
        choices=OBJECT_COLORINGS,
        default="own",
        help="the objects' colour in the demonstrations' images: their own (default) | random, one per episode",
    )


def add_stand_spread(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stand-spread",
        type=float,
        default=0.0,
        metavar="M",
        help="move each demonstration's stand (and the object on it) by an offset drawn from a disc of "
        "this radius, m (default 0: where the task puts it)",
    )


def add_nudge(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--nudge",
        type=float,
        default=0.0,
        metavar="MM",
        help="nudge each demonstration's object (with its stand) during the approach by a distance drawn "
        "from [0, MM] mm, the operator re-grasping it where it went (default 0: no nudge)",
    )


def add_touch_rate(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--touch-rate",
        type=float,
        default=0.0,
        metavar="RAD_S",
        help="grip_by_feel: the demonstrator closes the gripper this slowly from just outside the ball's "
        "surface to just inside, touching before it squeezes (default 0: no gentle touch)",
    )


# Numeric flags checked before any command runs: one line naming the flag, never a traceback.
POSITIVE_FLAGS = (
    "duration",
    "trials",
    "drawer_trials",
    "episodes",
    "collect_episodes",
    "steps",
    "time_cap",
    "depth",
    "stride",
)


NONNEGATIVE_FLAGS = (
    "seed",
    "workers",
    "execute_steps",
    "done_after_motion",
    "force_cutoff",
    "loader_workers",
    "snapshot_every",
)


def check_flags(args: argparse.Namespace) -> None:
    from biact_drake.autonomy.config import MIN_ENSEMBLE_RATE

    for names, test, words in (
        (POSITIVE_FLAGS, lambda v: v > 0, "> 0"),
        (NONNEGATIVE_FLAGS, lambda v: v >= 0, ">= 0"),
        (("ensemble_rate",), lambda v: v >= MIN_ENSEMBLE_RATE, f">= {MIN_ENSEMBLE_RATE:g}"),
    ):
        for name in names:
            value = getattr(args, name, None)
            if value is not None and not test(value):
                raise UserError(f"--{name.replace('_', '-')} must be {words}, got {value}")
