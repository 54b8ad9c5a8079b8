"""The Dynamixel bus driver: one arm's XM430-W350 servos in current mode, through ROBOTIS's SDK.

Per control period the loop makes two transactions per arm: one (Fast) Sync Read of Present
Current, Velocity and Position (addresses 126-135, contiguous) and one Sync Write of Goal
Current. Addresses, sizes and units come from the SDK's shipped control table
(:mod:`biact_drake.hardware.control_table`); the driver refuses a servo of another model.

Reads are where things go wrong on a real bus: a status packet lost or corrupted is retried
within what is left of the period (the SDK's receive timeout is cut to it), and a read that is
not recovered returns ``None``, so no wrong value reaches the controller (the loop holds the
step). A status packet with the Alert bit raises :class:`HardwareFault`, naming the servo and
what its Hardware Error Status says. Writes have no status packet (Sync Write is a broadcast):
a lost one leaves the servo at its last goal for one period, and the Bus Watchdog stops the
servos if the writes stop altogether.

SDK 4.1.0 does not byte-stuff the instruction packets it sends. The pattern FF FF FD cannot
occur in what this driver sends (IDs below 0xFD, 2-byte goal currents within ±1193, addresses and
lengths below 0x100), and :meth:`ServoBus.write_current` checks it anyway.
"""

from __future__ import annotations

import dataclasses as dc
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from biact_drake.core.errors import UserError
from biact_drake.hardware.config import BAUD_RATES, WATCHDOG_UNIT_MS, HardwareConfig
from biact_drake.hardware.control_table import ControlTable, load_control_table
from biact_drake.hardware.protocol import ALERT_BIT, contains_header_pattern, describe_hardware_error, encode

try:
    import dynamixel_sdk as sdk
except ImportError:  # pragma: no cover - the hardware extra is not installed
    sdk = None

# The block the loop reads each period: Present Current (2), Velocity (4), Position (4).
STATE_ITEMS = ("Present Current", "Present Velocity", "Present Position")
# XM430 firmware with Fast Sync Read (e-Manual: X430/540 from v45).
FAST_SYNC_READ_FIRMWARE = 45
CURRENT_MODE = 0
# The latency (ms) the SDK assumes of an adapter (its LATENCY_TIMER): what a transaction without a
# deadline waits for.
PATIENT_LATENCY_MS = 16.0
# How long an unpaced loop (the emulator's lockstep mode, on a pseudo-terminal only) waits for a
# reply, ms: it keeps no period, and an emulator on a loaded machine can take longer than the
# SDK's 34 ms to answer (a held step that real time did not cause); a packet the emulator drops on
# purpose then costs this much wall time.
UNPACED_PATIENCE_MS = 250.0


class BusError(UserError):
    """The bus or a servo on it cannot be used as configured (no answer, wrong model, bad setting)."""


class HardwareFault(RuntimeError):
    """A servo reported a hardware error (the Alert bit): the run must stop."""

    def __init__(self, label: str, servo_id: int, status: int):
        self.label, self.servo_id, self.status = label, servo_id, status
        super().__init__(
            f"{label} servo {servo_id}: hardware error {describe_hardware_error(status)} "
            f"(Hardware Error Status 0x{status:02X}); a servo switches its torque off on these"
        )


def require_sdk():
    if sdk is None:
        raise UserError("the real arms need the hardware extra: pip install -e '.[hardware]' (ROBOTIS's dynamixel-sdk)")
    return sdk


def _signed(value: int, size: int) -> int:
    bits = 8 * size
    return value - (1 << bits) if value & (1 << (bits - 1)) else value


class _TimedPort(sdk.PortHandler if sdk is not None else object):
    """The SDK's port, with receive timeouts sized from the adapter's latency timer (the SDK
    assumes 16 ms) and cut to the loop's deadline, so a lost packet costs part of a period, not 35 ms;
    a transaction without a deadline (set-up, checks) waits as long as the SDK would."""

    def __init__(self, port_name: str, latency_timer_ms: float):
        super().__init__(port_name)
        self.latency_timer_ms = latency_timer_ms
        self.deadline: float | None = None  # time.perf_counter() by which a reply must be in

    def setPacketTimeout(self, packet_length):  # noqa: N802 - the SDK's name
        self.packet_start_time = self.getCurrentTime()
        if self.deadline is None:  # set-up and checks: as patient as the SDK itself
            self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * PATIENT_LATENCY_MS + 2.0
            return
        if math.isinf(self.deadline):  # an unpaced loop: no period to keep
            self.packet_timeout = UNPACED_PATIENCE_MS
            return
        timeout_ms = self.tx_time_per_byte * packet_length + 2.0 * self.latency_timer_ms + 0.5
        self.packet_timeout = min(timeout_ms, max(0.05, (self.deadline - time.perf_counter()) * 1e3))


@dc.dataclass
class ServoInfo:
    """What ``hw check`` reports for one servo."""

    id: int
    model_number: int
    model: str
    firmware: int
    operating_mode: int
    torque_enabled: bool
    baud_rate_value: int
    return_delay_us: int
    current_limit_a: float
    watchdog_ms: int
    hardware_error: str


@dc.dataclass
class BusReading:
    """One period's raw reading of every servo, in the bus's ID order (signed register values)."""

    current: np.ndarray
    velocity: np.ndarray
    position: np.ndarray


@dc.dataclass
class BusCounters:
    reads: int = 0
    retried_reads: int = 0
    failed_reads: int = 0
    timeouts: int = 0
    corrupt: int = 0
    writes: int = 0


class ServoBus:
    """One Dynamixel bus: the servos ``ids`` behind ``port_name`` (one arm's, waist to gripper).

    Use as a context manager: leaving it (normally, on Ctrl-C or on any exception) switches every
    servo's torque off and closes the port. :meth:`open` pings and identifies the servos;
    :meth:`configure` puts them in current mode with the configured current limit (EEPROM, torque
    off); :meth:`enable` arms the Bus Watchdog and switches the torque on at zero current.
    """

    def __init__(self, port_name: str, ids: Sequence[int], config: HardwareConfig, *, label: str = "arm"):
        require_sdk()
        config.validate()
        self.port_name, self.ids, self.config, self.label = port_name, [int(i) for i in ids], config, label
        self.port = _TimedPort(port_name, config.latency_timer_ms)
        self.packets = sdk.PacketHandler(2.0)
        self.table: ControlTable | None = None
        self.firmware: dict[int, int] = {}
        self.counters = BusCounters()
        self.torque_on = False
        self._fast = False

    # -- connection ------------------------------------------------------------------------
    def __enter__(self) -> ServoBus:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> list[ServoInfo]:
        """Opens the port and identifies every servo; refuses a missing one or an unknown model."""
        if not self.port.setBaudRate(self.config.baud_rate):
            raise BusError(f"{self.label}: cannot open {self.port_name} at {self.config.baud_rate} bps")
        models = {}
        for servo in self.ids:
            model, result, error = self._retry(lambda s=servo: self.packets.ping(self.port, s))
            if result != sdk.COMM_SUCCESS:
                raise BusError(
                    f"{self.label}: servo {servo} does not answer on {self.port_name} at {self.config.baud_rate} bps "
                    f"({self.packets.getTxRxResult(result)}); check power, wiring and IDs, and scan with "
                    f"`biact-drake hw check --port {self.port_name} --baud 57600` (the factory baud rate)"
                )
            models[servo] = model
        if len(set(models.values())) != 1:
            raise BusError(f"{self.label}: the servos are of different models {models}; one arm is one model")
        self.table = load_control_table(next(iter(models.values())))
        for servo in self.ids:
            self.firmware[servo] = self.read_register(servo, "Firmware Version")
        self._fast = self.config.fast_sync_read and min(self.firmware.values()) >= FAST_SYNC_READ_FIRMWARE
        return [self.info(servo) for servo in self.ids]

    def close(self) -> None:
        """Torque off on every servo (retried), then the port closed. Never raises."""
        try:
            if self.port.is_open:
                self.disable()
        finally:
            if self.port.is_open:
                self.port.closePort()

    # -- registers -------------------------------------------------------------------------
    def _item(self, name: str):
        return self.table.item(name)

    def _retry(self, call, attempts: int = 3):
        for _ in range(attempts):
            reply = call()
            if reply[-2] == sdk.COMM_SUCCESS:
                return reply
        return reply

    def read_register(self, servo: int, name: str, *, signed: bool = False) -> int:
        item = self._item(name)
        value, result, error = self._retry(lambda: self._read(servo, item.address, item.size))
        if result != sdk.COMM_SUCCESS:
            raise BusError(f"{self.label}: cannot read {name} of servo {servo}: {self.packets.getTxRxResult(result)}")
        if error & ALERT_BIT:
            self._raise_fault(servo)
        if error:
            raise BusError(f"{self.label}: reading {name} of servo {servo}: {self.packets.getRxPacketError(error)}")
        return _signed(value, item.size) if signed else value

    def _read(self, servo: int, address: int, size: int):
        data, result, error = self.packets.readTxRx(self.port, servo, address, size)
        value = int.from_bytes(bytes(data[:size]), "little") if result == sdk.COMM_SUCCESS else 0
        return value, result, error

    def write_register(self, servo: int, name: str, value: int) -> None:
        item = self._item(name)
        data = list(encode(int(value), item.size))
        result, error = self._retry(lambda: self.packets.writeTxRx(self.port, servo, item.address, item.size, data))
        if result != sdk.COMM_SUCCESS:
            raise BusError(f"{self.label}: cannot write {name} of servo {servo}: {self.packets.getTxRxResult(result)}")
        if error & ALERT_BIT:
            self._raise_fault(servo)
        if error:
            raise BusError(
                f"{self.label}: writing {name} = {value} to servo {servo}: {self.packets.getRxPacketError(error)}"
            )

    def _raise_fault(self, servo: int) -> None:
        item = self._item("Hardware Error Status")
        status, result, _ = self._read(servo, item.address, item.size)
        raise HardwareFault(self.label, servo, status if result == sdk.COMM_SUCCESS else 0xFF)

    def info(self, servo: int) -> ServoInfo:
        unit = self.table.current_unit_a
        status = self.read_register(servo, "Hardware Error Status")
        return ServoInfo(
            id=servo,
            model_number=self.table.model_number,
            model=self.table.name,
            firmware=self.firmware.get(servo, self.read_register(servo, "Firmware Version")),
            operating_mode=self.read_register(servo, "Operating Mode"),
            torque_enabled=bool(self.read_register(servo, "Torque Enable")),
            baud_rate_value=self.read_register(servo, "Baud Rate"),
            return_delay_us=2 * self.read_register(servo, "Return Delay Time"),
            current_limit_a=round(self.read_register(servo, "Current Limit") * unit, 4),
            watchdog_ms=_signed(self.read_register(servo, "Bus Watchdog"), 1) * WATCHDOG_UNIT_MS,
            hardware_error=describe_hardware_error(status) if status else "none",
        )

    # -- set-up ----------------------------------------------------------------------------
    def current_limit_units(self) -> int:
        return int(np.floor(self.config.current_limit / self.table.current_unit_a))

    def configure(self) -> None:
        """Torque off, then current mode, the current limit (EEPROM: needs torque off) and replies
        without delay; writes only what differs, so the EEPROM is not worn by every start."""
        self.disable()
        wanted = {
            "Operating Mode": CURRENT_MODE,
            "Current Limit": self.current_limit_units(),
            "Return Delay Time": 0,
        }
        for servo in self.ids:
            for name, value in wanted.items():
                if self.read_register(servo, name) != value:
                    self.write_register(servo, name, value)
            if self.read_register(servo, "Baud Rate") != BAUD_RATES[self.config.baud_rate]:  # pragma: no cover
                raise BusError(f"{self.label}: servo {servo}'s Baud Rate register does not match the bus")

    def enable(self) -> None:
        """Zero goal current, the Bus Watchdog armed, torque on (every servo or none)."""
        self.write_current(np.zeros(len(self.ids), dtype=int))
        try:
            for servo in self.ids:
                self.write_register(servo, "Bus Watchdog", 0)  # clears a tripped watchdog
                self.write_register(servo, "Goal Current", 0)
                self.write_register(servo, "Torque Enable", 1)
                self.torque_on = True
                self.write_register(servo, "Bus Watchdog", self.config.watchdog_ms // WATCHDOG_UNIT_MS)
        except BaseException:
            self.disable()
            raise

    def disable(self) -> list[int]:
        """Torque off on every servo, each retried; returns the IDs that did not confirm (never raises)."""
        failed = []
        item = self._item("Torque Enable") if self.table is not None else None
        address = item.address if item is not None else 64
        self.port.deadline = None
        # A transaction cut short (Ctrl-C inside the SDK's receive loop) leaves the port marked busy,
        # and every later call would return COMM_PORT_BUSY without sending: free it first.
        self.port.is_using = False
        if self.port.is_open:
            self.port.clearPort()
        for servo in self.ids:
            for _ in range(5):
                result, error = self.packets.write1ByteTxRx(self.port, servo, address, 0)
                if result == sdk.COMM_SUCCESS:
                    break
            else:
                failed.append(servo)
        self.torque_on = False
        return failed

    # -- the loop's two transactions -------------------------------------------------------
    def read_state(self, deadline: float | None = None) -> BusReading | None:
        """Present current, velocity and position of every servo (signed raw values), or None when
        no good reading came back by ``deadline`` (time.perf_counter(); inf: an unpaced loop's
        patience, None: the SDK's) after the retries."""
        self.counters.reads += 1
        self.port.deadline = deadline
        try:
            for attempt in range(1 + self.config.read_retries):
                if attempt:
                    self.counters.retried_reads += 1
                    if deadline is not None and time.perf_counter() >= deadline:
                        break
                reading = self._sync_read()
                if reading is not None:
                    return reading
        finally:
            self.port.deadline = None
        self.counters.failed_reads += 1
        return None

    def _sync_read(self) -> BusReading | None:
        start = self._item(STATE_ITEMS[0]).address
        sizes = [self._item(name).size for name in STATE_ITEMS]
        length = sum(sizes)
        ids = bytes(self.ids)
        result = self.packets.syncReadTx(self.port, start, length, list(ids), len(ids), self._fast)
        if result != sdk.COMM_SUCCESS:
            return self._failed(result)
        blocks: list[tuple[int, bytes]] = []
        if self._fast:
            raw, result, _ = self.packets.fastSyncReadRx(self.port, sdk.BROADCAST_ID, (length + 4) * len(ids))
            if result != sdk.COMM_SUCCESS:
                return self._failed(result)
            for k, servo in enumerate(self.ids):  # ERR ID DATA CRC per servo, in the instruction's order
                block = raw[k * (length + 4) : (k + 1) * (length + 4)]
                if len(block) < length + 2 or block[1] != servo:
                    return self._failed(sdk.COMM_RX_CORRUPT)
                blocks.append((block[0], bytes(block[2 : 2 + length])))
        else:
            for servo in self.ids:
                data, result, error = self.packets.readRx(self.port, servo, length)
                if result != sdk.COMM_SUCCESS:
                    return self._failed(result)
                blocks.append((error, bytes(data[:length])))
        for servo, (error, _) in zip(self.ids, blocks, strict=True):
            if error & ALERT_BIT:
                self._raise_fault(servo)
        values = []
        for offset, size in zip(np.cumsum([0, *sizes[:-1]]), sizes, strict=True):
            values.append(
                np.array([_signed(int.from_bytes(data[offset : offset + size], "little"), size) for _, data in blocks])
            )
        return BusReading(current=values[0], velocity=values[1], position=values[2])

    def _failed(self, result: int) -> None:
        if result == sdk.COMM_RX_TIMEOUT:
            self.counters.timeouts += 1
        else:
            self.counters.corrupt += 1
        return None

    def write_current(self, units: np.ndarray) -> None:
        """Goal Current of every servo (raw, signed), clamped to the configured limit, one Sync Write."""
        item = self._item("Goal Current")
        limit = self.current_limit_units()
        units = np.clip(np.rint(np.asarray(units, dtype=float)), -limit, limit).astype(int)
        params = []
        for servo, value in zip(self.ids, units, strict=True):
            params += [servo, *encode(int(value), item.size)]
        if contains_header_pattern(bytes(params)):  # pragma: no cover - impossible for these values
            raise RuntimeError(f"goal currents {units} would need byte stuffing, which the SDK does not do")
        self.packets.syncWriteTxOnly(self.port, item.address, item.size, params, len(params))
        self.counters.writes += 1


def latency_timer_ms(port_name: str) -> int | None:
    """The USB-serial adapter's latency timer (ms) from sysfs, or None when the port has none (a pty,
    an ACM device, another OS)."""
    name = os.path.basename(os.path.realpath(port_name))
    path = Path("/sys/bus/usb-serial/devices") / name / "latency_timer"
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def scan(port_name: str, config: HardwareConfig, ids: Sequence[int] | None = None) -> dict:
    """What ``hw check`` reports: the servos that answer (a broadcast ping unless ``ids`` are given),
    each with its model, firmware, mode and limits, and the port's latency timer."""
    require_sdk()
    port = _TimedPort(port_name, config.latency_timer_ms)
    packets = sdk.PacketHandler(2.0)
    if not port.setBaudRate(config.baud_rate):
        raise BusError(f"cannot open {port_name} at {config.baud_rate} bps")
    try:
        if ids is None:
            found, _ = packets.broadcastPing(port)
            ids = sorted(found)
        else:
            ids = [i for i in ids if any(packets.ping(port, i)[1] == sdk.COMM_SUCCESS for _ in range(3))]
    finally:
        port.closePort()
    report = {"port": port_name, "baud_rate": config.baud_rate, "servos": [], "warnings": []}
    latency = latency_timer_ms(port_name)
    report["latency_timer_ms"] = latency
    if latency is not None and latency > 1:
        report["warnings"].append(
            f"the adapter's latency timer is {latency} ms: each read waits that long; set it to 1 with "
            f"`echo 1 | sudo tee /sys/bus/usb-serial/devices/{os.path.basename(os.path.realpath(port_name))}"
            "/latency_timer` (docs/hardware.md has a udev rule that keeps it)"
        )
    if not ids:
        report["warnings"].append(f"no servo answered at {config.baud_rate} bps (the factory default is 57600)")
        return report
    bus = ServoBus(port_name, ids, config, label="bus")
    try:
        for info in bus.open():
            report["servos"].append(dc.asdict(info))
            if info.operating_mode != CURRENT_MODE:
                report["warnings"].append(
                    f"servo {info.id} is in operating mode {info.operating_mode}; hw teleop/run set current mode (0)"
                )
    except BusError as error:
        report["warnings"].append(str(error))
    finally:
        bus.port.closePort()  # a check changes nothing: no torque off either (it was never switched on)
    return report
