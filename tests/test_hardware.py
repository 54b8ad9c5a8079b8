"""The real arms' code, run as a lab would run it: ``biact-drake hw ...`` through ROBOTIS's SDK
against ``biact-drake hw emulate`` (pseudo-terminals answering Dynamixel Protocol 2.0 from the
simulated arms). The protocol's own tests are in test_hardware_protocol.py."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("dynamixel_sdk")

from biact_drake import cli  # noqa: E402
from biact_drake.core.config import ConfigError  # noqa: E402
from biact_drake.hardware.arm import ArmReading, JointLimitError, guard_joint_limits  # noqa: E402
from biact_drake.hardware.config import (  # noqa: E402
    ArmCalibration,
    HardwareConfig,
    JointCalibration,
    load_calibration,
    save_calibration,
)

CLI = [sys.executable, "-m", "biact_drake.cli"]
# The contact scenario: the press has settled by 4 s (station/scenarios.py); 4.5 s keeps half a
# second of it for the force figures.
CONTACT_SECONDS, SETTLED_AFTER = 4.5, 4.0
IMAGE_SIZE = "48x64"


class Emulator:
    """``hw emulate`` in a subprocess: its ports (first stdout line) and, once stopped, its report."""

    def __init__(self, *args: str):
        self.process = subprocess.Popen(
            [*CLI, "hw", "emulate", "--json", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"hw emulate did not start: {self.process.stderr.read()}")
        self.ports = json.loads(line)

    def stop(self) -> dict:
        self.process.send_signal(signal.SIGTERM)
        out, err = self.process.communicate(timeout=60)
        assert self.process.returncode == 0, err
        return json.loads(out.strip().splitlines()[-1])


def hw(*args: str) -> tuple[int, dict | None, str]:
    """``biact-drake hw ARGS`` in this process (the emulator is the other end of the ptys): its exit
    code, its one JSON object (or None) and its stderr. The signal tests start it as a process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(["hw", *args])
    text = out.getvalue().strip()
    try:
        return code, json.loads(text) if text else None, err.getvalue()
    except json.JSONDecodeError:
        raise AssertionError(f"hw {' '.join(args)}: no JSON on stdout ({text!r}); stderr: {err.getvalue()}") from None


def write_video(path: Path, frames: int = 30, size=(80, 60)) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, size)
    for k in range(frames):
        frame = np.zeros((size[1], size[0], 3), np.uint8)
        frame[:] = (8 * k, 100, 255 - 8 * k)  # BGR, a colour per frame
        writer.write(frame)
    writer.release()
    return path


def running_teleop(emulator: Emulator, *args: str) -> subprocess.Popen:
    """``hw teleop`` for 60 s against ``emulator``, as a process (the signal tests signal it),
    returned once its stderr says the torque is on and the loop runs."""
    client = subprocess.Popen(
        [*CLI, "hw", "teleop", "--leader", emulator.ports["leader"], "--follower", emulator.ports["follower"],
         "--duration", "60", "--json", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    for line in client.stderr:
        if "torque on, running" in line:
            return client
    raise AssertionError(f"the client ended before it ran: {client.communicate()}")


def torque_all_off(report: dict) -> bool:
    return all(not servo["torque_enabled"] for servos in report["servos"].values() for servo in servos)


# -- calibration and limits (no bus) ------------------------------------------------------------


def test_calibration_round_trip_and_crafted_files(tmp_path):
    calibration = ArmCalibration(elbow=JointCalibration(id=13, zero=1900, direction=-1, lower=-1.5, upper=1.4))
    path = save_calibration(calibration, tmp_path / "arm.yaml")
    assert load_calibration(path) == calibration
    counts = np.array([2048, 2100, 1800, 2048, 3000])
    assert np.allclose(calibration.counts(calibration.angles(counts)), counts)
    # A multi-turn count (current mode keeps counting from power-up) reads as within one turn.
    assert np.allclose(calibration.angles(counts + 4096), calibration.angles(counts))

    marker = tmp_path / "ran"
    crafted = {
        "tag": f"waist: !!python/object/apply:os.system ['touch {marker}']\n",
        "unknown key": "waist: {id: 11, speed: 3}\n",
        "direction": "elbow: {id: 13, direction: 2}\n",
        "zero": "wrist: {id: 14, zero: 5000}\n",
        "limits": "gripper: {id: 15, lower: 1.0, upper: 0.5}\n",
        "duplicate ids": "shoulder: {id: 11}\n",
        "not yaml": "waist: [unclosed\n",
    }
    for name, text in crafted.items():
        (tmp_path / "bad.yaml").write_text(text)
        with pytest.raises(ConfigError) as error:
            load_calibration(tmp_path / "bad.yaml")
        assert "\n" not in str(error.value), name
    assert not marker.exists()


def test_joint_limit_guard():
    config = HardwareConfig()
    lower, upper = np.full(5, -1.0), np.full(5, 1.0)
    inside = ArmReading(np.zeros(5), np.zeros(5), np.zeros(5))
    command = np.array([0.5, -0.5, 1.0, -1.0, 0.0])
    assert np.array_equal(guard_joint_limits(command, inside, lower, upper, config, "follower"), command)
    # Past the upper limit by 0.1 rad: the outward (positive) part is cut and a spring pulls back.
    past = ArmReading(np.array([1.1, 0, 0, 0, 0]), np.zeros(5), np.zeros(5))
    guarded = guard_joint_limits(np.array([2.0, 0, 0, 0, 0]), past, lower, upper, config, "follower")
    assert guarded[0] == pytest.approx(-config.limit_gain * 0.1)
    far = ArmReading(np.array([0, 0, -1.0 - 2 * config.limit_margin, 0, 0]), np.zeros(5), np.zeros(5))
    with pytest.raises(JointLimitError, match="follower elbow"):
        guard_joint_limits(np.zeros(5), far, lower, upper, config, "follower")


def test_opencv_camera_reads_a_video_file(tmp_path):
    from pydrake.systems.analysis import Simulator

    from biact_drake.hardware.cameras import CameraError, OpenCvCamera

    video = write_video(tmp_path / "clip.avi")
    camera = OpenCvCamera("gripper", str(video), height=48, width=64, period=0.01)
    simulator = Simulator(camera)
    simulator.AdvanceTo(0.205)  # the last sample is the one at t = 0.2 s
    image = camera.image_output.Eval(simulator.get_context())
    assert image.data.shape == (48, 64, 4)
    # At t = 0.2 s a 30 fps file shows frame 6: its colour, converted BGR → RGB.
    assert np.allclose(image.data[24, 32, :3], (255 - 8 * 6, 100, 8 * 6), atol=6)
    camera.close()
    with pytest.raises(CameraError, match="neither a video file nor a device"):
        OpenCvCamera("gripper", str(tmp_path / "missing.avi"), height=48, width=64, period=0.01)


# -- check, calibrate and bilateral teleoperation through the SDK ------------------------------


@pytest.fixture(scope="module")
def lockstep_contact(tmp_path_factory):
    """``hw check``, ``hw calibrate`` and a recorded ``hw teleop`` against one lockstep contact
    emulator whose follower is mounted off-centre and partly reversed (so calibration matters)."""
    out = tmp_path_factory.mktemp("hw_contact")
    mount = ArmCalibration(
        **{
            name: JointCalibration(id=11 + k, zero=zero, direction=direction, lower=joint.lower, upper=joint.upper)
            for k, (name, zero, direction, joint) in enumerate(
                zip(
                    ("waist", "shoulder", "elbow", "wrist", "gripper"),
                    (2000, 2150, 1900, 2048, 2300),
                    (1, -1, 1, -1, 1),
                    ArmCalibration().joints,
                    strict=True,
                )
            )
        }
    )
    save_calibration(mount, out / "mount.yaml")
    video = write_video(out / "camera.avi")
    emulator = Emulator("--scenario", "contact", "--lockstep", "--mount-follower", str(out / "mount.yaml"))
    try:
        leader, follower = emulator.ports["leader"], emulator.ports["follower"]
        check = hw("check", "--port", follower, "--ids", "11,12,13,14,15", "--json")
        low_baud = hw("check", "--port", follower, "--ids", "11", "--baud", "57600", "--json")
        calibrate = hw(
            "calibrate",
            "--port",
            follower,
            "--out",
            str(out / "follower.yaml"),
            "--yes",
            "--directions",
            "1,-1,1,-1,1",
            "--json",
        )
        teleop = hw(
            "teleop",
            "--leader",
            leader,
            "--follower",
            follower,
            "--follower-calibration",
            str(out / "follower.yaml"),
            "--duration",
            str(CONTACT_SECONDS),
            "--settled-after",
            str(SETTLED_AFTER),
            "--lockstep",
            "--record",
            str(out / "episodes"),
            "--camera",
            f"gripper={video}",
            "--camera",
            f"overhead={video}",
            "--image-size",
            IMAGE_SIZE,
            "--json",
        )
    finally:
        report = emulator.stop()
    return {"out": out, "mount": mount, "check": check, "low_baud": low_baud, "calibrate": calibrate,
            "teleop": teleop, "report": report}  # fmt: skip


def test_check_reports_the_servos(lockstep_contact):
    code, report, _ = lockstep_contact["check"]
    assert code == 0
    assert [s["id"] for s in report["servos"]] == [11, 12, 13, 14, 15]
    assert all(s["model"] == "XM430-W350" and s["firmware"] >= 45 for s in report["servos"])
    # The emulator's servos come up in position mode, as from the factory: check says so.
    assert any("operating mode 3" in warning for warning in report["warnings"])
    code, report, _ = lockstep_contact["low_baud"]
    assert code == 1 and not report["servos"]
    assert "factory default is 57600" in " ".join(report["warnings"]) or report["warnings"]


def test_calibrate_finds_the_mounting(lockstep_contact):
    code, summary, err = lockstep_contact["calibrate"]
    assert code == 0, err
    calibration = load_calibration(lockstep_contact["out"] / "follower.yaml")
    mount = lockstep_contact["mount"]
    for found, true in zip(calibration.joints, mount.joints, strict=True):
        assert abs(found.zero - true.zero) <= 1 and found.direction == true.direction


def test_lockstep_contact_teleop_matches_the_simulation(lockstep_contact):
    from biact_drake.station.config import StationConfig
    from biact_drake.station.scenarios import make_scenario, run_teleop

    code, real, err = lockstep_contact["teleop"]
    assert code == 0 and real["stop_reason"] is None, err
    scenario = make_scenario("contact", StationConfig())
    sim = run_teleop(scenario, duration=CONTACT_SECONDS).summary()
    # Within twice the simulation's figures (plus one encoder count for a joint that the
    # simulation tracks exactly, and the force estimates' quantisation jitter for the sum).
    count = 2 * np.pi / 4096
    assert np.all(np.array(real["tracking_rms_rad"]) <= 2 * np.array(sim["tracking_rms_rad"]) + count)
    assert np.all(np.abs(real["force_sum_mean_nm"]) <= 2 * np.abs(sim["force_sum_mean_nm"]) + 0.01)
    assert real["peak_current_a"] < real["current_limit_a"]
    assert real["held_steps"] == 0 and real["periods"] == round(CONTACT_SECONDS * 1000)
    assert torque_all_off(lockstep_contact["report"])


def test_recorded_teleop_episode_trains(lockstep_contact, tmp_path):
    from policy_support import tiny_config

    from biact_drake.data.episodes import read_episode
    from biact_drake.policy.train import train

    _, real, _ = lockstep_contact["teleop"]
    episode = read_episode(real["episode"])
    assert len(episode) == round(CONTACT_SECONDS * 100)
    assert episode.images["gripper"].shape[1:] == (48, 64, 3)
    assert episode.plant_positions is None and episode.attrs["stop_reason"] == ""
    # The follower's τ̂ shows the press on the dome, as a simulated recording's does.
    assert np.abs(episode.follower[-20:, 11]).mean() > 0.1
    config = tiny_config(image_height=48, image_width=64, steps=3, val_every=3, chunk_size=10, batch_size=4)
    train(Path(real["episode"]).parent, config, tmp_path / "run", progress=False, log=lambda _: None, loader_workers=0)
    assert (tmp_path / "run" / "last.pt").is_file()


# -- faults --------------------------------------------------------------------------------------


def test_lost_corrupt_and_overload_status_packets():
    """A dropped and a corrupted status packet are retried within the period; four dropped in a
    row (past the two retries) hold the step; an overloaded servo stops the run, named."""
    emulator = Emulator(
        "--lockstep", "--fault", "drop:follower:0.1:1", "--fault", "corrupt:leader:0.2:1",
        "--fault", "drop:follower:0.3:4", "--fault", "overload:follower:elbow:0.5",
    )  # fmt: skip
    try:
        code, summary, err = hw(
            "teleop", "--leader", emulator.ports["leader"], "--follower", emulator.ports["follower"],
            "--duration", "2", "--lockstep", "--json",
        )  # fmt: skip
    finally:
        report = emulator.stop()
    assert code == 1
    assert "follower servo 13" in summary["stop_reason"] and "overload" in summary["stop_reason"], summary
    assert summary["bus"]["follower"]["timeouts"] >= 5 and summary["bus"]["leader"]["corrupt"] >= 1
    assert summary["held_steps"] == 1
    assert 0.45 < summary["sim_seconds"] < 0.55
    assert torque_all_off(report)
    assert "stopped: follower servo 13" in err


def test_a_stalled_loop_is_stopped_by_the_watchdog(tmp_path):
    """In real time (the watchdog runs on the wall clock), at a rate any machine keeps (25 Hz: on a
    loaded two-core host one period's reads and writes of the ten emulated servos took 24 ms at the
    95th percentile, and the loop rightly refused 50 Hz). The emulator answers within a plant step
    or two of 1 ms (a Python simulation on two cores shared with the other tests), so the receive
    timeouts and held steps allow for that latency."""
    (tmp_path / "hw.yaml").write_text("latency_timer_ms: 8.0\nmax_held_steps: 20\n")
    emulator = Emulator("--rate", "25")
    try:
        client = running_teleop(emulator, "--rate", "25", "--hardware-config", str(tmp_path / "hw.yaml"))
        time.sleep(1.0)  # a second of periods before the stall
        client.send_signal(signal.SIGSTOP)  # the loop stalls ...
        time.sleep(0.5)  # ... past the 100 ms watchdog
        client.send_signal(signal.SIGCONT)
        out, err = client.communicate(timeout=60)
    finally:
        report = emulator.stop()
    assert out, err
    summary = json.loads(out)
    assert client.returncode == 1 and "stalled" in summary["stop_reason"], err
    tripped = {(e["arm"], e["servo"]) for e in report["events"] if e["event"] == "watchdog tripped"}
    assert len(tripped) == 10
    assert torque_all_off(report)


def test_ctrl_c_switches_the_torque_off_and_keeps_the_data(tmp_path):
    video = write_video(tmp_path / "camera.avi")
    emulator = Emulator("--lockstep")
    try:
        client = running_teleop(
            emulator, "--lockstep", "--record", str(tmp_path), "--camera", f"gripper={video}",
            "--camera", f"overhead={video}", "--image-size", IMAGE_SIZE,
        )  # fmt: skip
        time.sleep(1.5)  # some recorded samples (lockstep: about a third of real time)
        client.send_signal(signal.SIGINT)
        out, err = client.communicate(timeout=60)
    finally:
        report = emulator.stop()
    assert out, err
    summary = json.loads(out)
    assert client.returncode == 1 and summary["stop_reason"] == "interrupted", err
    assert torque_all_off(report)
    from biact_drake.data.episodes import read_episode

    # Every period the loop ran is in the file (a count, not a time: a loaded host runs fewer).
    recorded = len(read_episode(summary["episode"]))
    assert recorded > 0 and abs(recorded - summary["sim_seconds"] * 100) <= 1, (recorded, summary["sim_seconds"])


def test_a_rate_the_loop_cannot_keep_is_refused():
    emulator = Emulator()
    try:
        code, summary, err = hw(
            "teleop", "--leader", emulator.ports["leader"], "--follower", emulator.ports["follower"],
            "--duration", "5", "--rate", "5000", "--json",
        )  # fmt: skip
    finally:
        report = emulator.stop()
    assert code == 1 and "cannot keep 5000 Hz" in summary["stop_reason"], err
    assert summary["periods"] < 5 * 5000
    assert torque_all_off(report)


def test_lockstep_is_refused_on_a_real_adapter():
    code, _, err = hw("teleop", "--leader", "/dev/ttyUSB0", "--follower", "/dev/ttyUSB1", "--lockstep")
    assert code == 2 and "calibration" in err or "pseudo-terminals" in err


# -- a policy on the real follower ---------------------------------------------------------------


def test_hw_run_with_a_tiny_policy_holds_no_unsafe_step(tiny_checkpoint, tmp_path):
    video = write_video(tmp_path / "camera.avi")
    emulator = Emulator("--lockstep")
    try:
        code, summary, err = hw(
            "run", "--follower", emulator.ports["follower"], "--policy", str(tiny_checkpoint), "--duration", "1",
            "--lockstep", "--camera", f"gripper={video}", "--camera", f"overhead={video}", "--backend", "torch",
            "--json",
        )  # fmt: skip
    finally:
        report = emulator.stop()
    assert code == 0 and summary["stop_reason"] is None, err
    assert summary["policy_queries"] >= 1 and summary["policy_held_steps"] == 0
    assert summary["held_steps"] == 0 and summary["periods"] == 1000
    assert torque_all_off(report)


def test_bench_hw_prints_its_figures():
    result = subprocess.run(
        [*CLI, "bench", "hw", "--rates", "100", "--duration", "1", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)["rates"]["100"]
    # A figure, not a target: a run's rate and jitter, or the reason the loop refused or stopped.
    assert set(figures) >= {"loop_hz", "jitter_ms", "period_ms", "periods", "late_periods", "stop_reason"}
    assert (figures["periods"] > 0 and "p99" in figures["jitter_ms"]) or figures["stop_reason"]


@pytest.mark.skipif(not os.path.exists("/dev/ttyUSB0"), reason="no real adapter here")
def test_a_real_adapter_answers():  # pragma: no cover - needs the arms
    code, report, _ = hw("check", "--port", "/dev/ttyUSB0", "--json")
    assert code == 0 and report["servos"]
