"""The Dynamixel layer without Drake: the Protocol 2.0 codec against the e-Manual's bytes, the SDK's control
table, the emulated servos' rules, and the real SDK (``dynamixel_sdk``) talking to an emulated bus over a pty."""

from __future__ import annotations

import math
import os
import random
import threading
import time
import tty

import pytest

from biact_drake.core.errors import UserError
from biact_drake.hardware import control_table as ct
from biact_drake.hardware import protocol as p
from biact_drake.hardware.pty import PtyEndpoint, serve
from biact_drake.hardware.servo import EmulatedServo
from biact_drake.hardware.servo_bus import EmulatedBus

sdk = pytest.importorskip("dynamixel_sdk")

H = bytes.fromhex

# §6.1 of the notes: the Protocol 2.0 e-Manual's examples (XM430-W210: model 0x0406, firmware 0x26), then
# §6.2: bytes SDK 4.1.0 sent to an XM430-W350. (id, instruction, params, packet)
INSTRUCTIONS = [
    (1, p.PING, "", "FF FF FD 00 01 03 00 01 19 4E"),
    (0xFE, p.PING, "", "FF FF FD 00 FE 03 00 01 31 42"),
    (1, p.READ, "84 00 04 00", "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"),
    (1, p.WRITE, "74 00 00 02 00 00", "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89"),
    (1, p.REG_WRITE, "68 00 C8 00 00 00", "FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E"),
    (1, p.ACTION, "", "FF FF FD 00 01 03 00 05 02 CE"),
    (1, p.FACTORY_RESET, "01", "FF FF FD 00 01 04 00 06 01 A1 E6"),
    (1, p.REBOOT, "", "FF FF FD 00 01 03 00 08 2F 4E"),
    (1, p.CLEAR, "01 44 58 4C 22", "FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC"),
    (0xFE, p.SYNC_READ, "84 00 04 00 01 02", "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"),
    (0xFE, p.SYNC_WRITE, "74 00 04 00 01 96 00 00 00 02 AA 00 00 00", "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87"),
    (0xFE, p.BULK_READ, "01 90 00 02 00 02 92 00 01 00", "FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05"),
    (0xFE, p.BULK_WRITE, "01 20 00 02 00 A0 00 02 1F 00 01 00 50", "FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68"),
    (0xFE, p.FAST_SYNC_READ, "84 00 04 00 03 07 04", "FF FF FD 00 FE 0A 00 8A 84 00 04 00 03 07 04 20 F2"),
    # The e-Manual prints CRC `20 F2` for this one, copied from the Fast Sync Read example above; the CRC
    # of these bytes is `DA 2D` (checked against the SDK's updateCRC too).
    (0xFE, p.FAST_BULK_READ, "03 84 00 04 00 07 7C 00 02 00 04 92 00 01 00", "FF FF FD 00 FE 12 00 9A 03 84 00 04 00 07 7C 00 02 00 04 92 00 01 00 DA 2D"),
    (1, p.WRITE, "40 00 01", "FF FF FD 00 01 06 00 03 40 00 01 DB 66"),
    (1, p.WRITE, "0B 00 01", "FF FF FD 00 01 06 00 03 0B 00 01 47 63"),
    (1, p.READ, "7E 00 02 00", "FF FF FD 00 01 07 00 02 7E 00 02 00 35 49"),
    (9, p.READ, "40 00 01 00", "FF FF FD 00 09 07 00 02 40 00 01 00 0C 5B"),
    (1, p.FACTORY_RESET, "02", "FF FF FD 00 01 04 00 06 02 AB E6"),
    (0xFE, p.SYNC_READ, "7E 00 0A 00 01 02", "FF FF FD 00 FE 09 00 82 7E 00 0A 00 01 02 38 92"),
    (0xFE, p.FAST_SYNC_READ, "7E 00 0A 00 01 02", "FF FF FD 00 FE 09 00 8A 7E 00 0A 00 01 02 BB 1A"),
    (0xFE, p.SYNC_WRITE, "66 00 02 00 01 9C FF 02 64 00", "FF FF FD 00 FE 0D 00 83 66 00 02 00 01 9C FF 02 64 00 84 6C"),
]  # fmt: skip
STATUSES = [  # (id, error, params, packet)
    (1, 0, "06 04 26", "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D"),
    (2, 0, "06 04 26", "FF FF FD 00 02 07 00 55 00 06 04 26 6F 6D"),
    (1, 0, "A6 00 00 00", "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"),
    (1, 0, "", "FF FF FD 00 01 04 00 55 00 A1 0C"),
    (2, 0, "1F 08 00 00", "FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE"),
    (1, 0, "77 00", "FF FF FD 00 01 06 00 55 00 77 00 C3 69"),
    (2, 0, "24", "FF FF FD 00 02 05 00 55 00 24 8B A9"),
    (1, 0, "FC 03 30", "FF FF FD 00 01 07 00 55 00 FC 03 30 59 43"),
    (1, 0x80, "", "FF FF FD 00 01 04 00 55 80 A2 8F"),
    (1, 0x07, "", "FF FF FD 00 01 04 00 55 07 B0 8C"),
    (1, 0, "9C FF", "FF FF FD 00 01 06 00 55 00 9C FF CE 91"),
    (1, 0, "9C FF 05 00 00 00 00 08 00 00", "FF FF FD 00 01 0E 00 55 00 9C FF 05 00 00 00 00 08 00 00 05 09"),
    (1, 0, "FF FF FD 00", "FF FF FD 00 01 09 00 55 00 FF FF FD FD 00 D8 9C"),  # stuffed: LEN counts the extra FD
]
FAST_STATUSES = [  # (blocks, packet): running CRCs after each block, no stuffing
    ([(0, 3, "A6 00 00 00"), (0, 7, "1F 08 00 00"), (0, 4, "FF 03 00 00")], "FF FF FD 00 FE 19 00 55 00 03 A6 00 00 00 84 08 00 07 1F 08 00 00 16 CA 00 04 FF 03 00 00 D1 9E"),
    ([(0, 3, "A6 00 00 00"), (0, 7, "A5 01"), (0, 4, "1F")], "FF FF FD 00 FE 14 00 55 00 03 A6 00 00 00 67 A4 00 07 A5 01 24 74 00 04 1F D9 C1"),
    ([(0, 1, "9C FF 05 00 00 00 00 08 00 00"), (0, 2, "10 00 FB FF FF FF FF 07 00 00")], "FF FF FD 00 FE 1D 00 55 00 01 9C FF 05 00 00 00 00 08 00 00 9E 62 00 02 10 00 FB FF FF FF FF 07 00 00 80 B3"),
]  # fmt: skip


def test_crc_check_value_and_every_vector():
    assert p.crc16(b"123456789") == 0xFEE8
    assert p.crc16(b"6789", p.crc16(b"12345")) == 0xFEE8  # piecewise
    packets = [H(v[3]) for v in INSTRUCTIONS + STATUSES] + [H(v[1]) for v in FAST_STATUSES]
    for packet in packets:
        assert p.crc16(packet[:-2]) == p.decode(packet[-2:], signed=False), packet.hex(" ")
        assert p.crc16(packet[:-2]) == sdk.Protocol2PacketHandler().updateCRC(0, list(packet), len(packet) - 2)


@pytest.mark.parametrize(("servo_id", "instruction", "params", "packet"), INSTRUCTIONS)
def test_instruction_packets(servo_id, instruction, params, packet):
    assert p.instruction_packet(servo_id, instruction, H(params)) == H(packet)
    assert p.parse_packets(H(packet)) == [p.Packet(servo_id, instruction, H(params))]


@pytest.mark.parametrize(("servo_id", "error", "params", "packet"), STATUSES)
def test_status_packets(servo_id, error, params, packet):
    assert p.status_packet(servo_id, error, H(params)) == H(packet)
    assert p.parse_packets(H(packet)) == [p.Packet(servo_id, p.STATUS, H(params), error=error)]


@pytest.mark.parametrize(("blocks", "packet"), FAST_STATUSES)
def test_fast_status_packets(blocks, packet):
    blocks = [(error, servo_id, H(data)) for error, servo_id, data in blocks]
    assert p.fast_status_packet(blocks) == H(packet)
    (parsed,) = p.parse_packets(H(packet))
    assert p.split_fast_status(parsed, [len(data) for _, _, data in blocks]) == blocks


def test_stuffing_both_ways():
    rng = random.Random(7)
    bodies = [b"\xff\xff\xfd", b"\xff\xff\xfd\xfd", b"\xff\xff\xff\xfd", b"\xff\xff\xfd\xff\xff\xfd", b"\x03\xff"]
    bodies += [bytes(rng.choice(b"\xff\xfd\x00") for _ in range(rng.randrange(1, 12))) for _ in range(300)]
    for body in bodies:
        stuffed = p.stuff(body)
        assert p.unstuff(stuffed) == body
        assert p.HEADER not in stuffed  # no false header appears
        assert len(stuffed) == len(body) + body.count(b"\xff\xff\xfd")
    assert p.stuff(b"\x00\xff\xff\xfd\x00") == b"\x00\xff\xff\xfd\xfd\x00"
    # An instruction carrying the pattern: stuffed on the wire, unstuffed by the reader.
    params = b"\x74\x00" + p.encode(0x00FDFFFF, 4)
    assert p.contains_header_pattern(params) and not p.contains_header_pattern(b"\x66\x00\xff\xff")
    packet = p.instruction_packet(1, p.WRITE, params)
    assert p.decode(packet[5:7], False) == len(params) + 4  # INST + params + stuffed FD + CRC
    assert p.parse_packets(packet) == [p.Packet(1, p.WRITE, params)]
    # What SDK 4.1.0 actually sends for it (never stuffed, §3.3) still parses by LEN; FF FF FD 00 is no stuffing.
    assert p.parse_packets(H("FF FF FD 00 01 09 00 03 74 00 FF FF FD 00 C9 07")) == [p.Packet(1, p.WRITE, params)]


def test_sdk_decodes_stuffed_status():
    packet = p.status_packet(1, 0, p.encode(0x00FDFFFF, 4))
    assert p.decode(packet[5:7], False) == 9  # 55 ERR + 4 data + 1 stuffed + CRC
    handler = sdk.Protocol2PacketHandler()
    unstuffed = handler.removeStuffing(list(packet))
    assert unstuffed[9:13] == list(p.encode(0x00FDFFFF, 4))
    assert _sdk_read(packet, 132, 4) == (0x00FDFFFF, sdk.COMM_SUCCESS, 0)


@pytest.mark.parametrize("error", [p.ALERT, p.ACCESS, p.ALERT | p.DATA_RANGE])
def test_sdk_decodes_status_error_bits(error):
    assert _sdk_read(p.status_packet(3, error, p.encode(-269, 2)), 126, 2) == (65536 - 269, sdk.COMM_SUCCESS, error)


class _CannedPort:
    """Just enough of a PortHandler for the SDK's read path: every write is answered with ``reply``."""

    def __init__(self, reply: bytes):
        self.reply, self.buffer, self.is_using = reply, bytearray(), False

    def clearPort(self):  # noqa: N802 (the SDK's names)
        self.buffer.clear()

    def writePort(self, packet):  # noqa: N802
        self.buffer += self.reply
        return len(packet)

    def setPacketTimeout(self, length):  # noqa: N802
        pass

    def readPort(self, length):  # noqa: N802
        data = bytes(self.buffer[:length])
        del self.buffer[:length]
        return data

    def isPacketTimeout(self):  # noqa: N802
        return True


def _sdk_read(reply: bytes, address: int, length: int) -> tuple[int, int, int]:
    handler = sdk.Protocol2PacketHandler()
    read = {2: handler.read2ByteTxRx, 4: handler.read4ByteTxRx}[length]
    return read(_CannedPort(reply), p.decode(reply[4:5], False), address)


def test_reader_is_incremental_and_resyncs():
    a = p.instruction_packet(1, p.READ, b"\x84\x00\x04\x00")
    b = p.status_packet(2, 0, b"\xff\xff\xfd\x00")
    bad = bytearray(p.instruction_packet(3, p.PING))
    bad[-1] ^= 1
    stream = b"\x00\xff\xff" + a + bytes(bad) + b"\xff\xff\xfd\x00\x01\xff\xff" + b + a
    reader = p.PacketReader()
    items = [item for byte in stream for item in reader.feed(bytes([byte]))]  # byte by byte
    assert items == p.parse_packets(stream)  # ... the same as in one piece
    packets = [item for item in items if isinstance(item, p.Packet)]
    corrupt = [item for item in items if isinstance(item, p.CorruptPacket)]
    assert [(x.id, x.instruction) for x in packets] == [(1, p.READ), (2, p.STATUS), (1, p.READ)]
    assert packets[1].params == b"\xff\xff\xfd\x00" and reader.pending == 0
    assert [c.reason for c in corrupt] == ["CRC mismatch", "impossible ID 1 or LEN 65535"]


def test_integer_helpers_and_descriptions():
    assert p.encode(-100, 2) == b"\x9c\xff" and p.decode(b"\x9c\xff", signed=True) == -100
    assert p.encode(0xFFFF, 2) == b"\xff\xff" and p.decode(b"\xff\xff", signed=False) == 0xFFFF
    with pytest.raises(ValueError):
        p.encode(1 << 16, 2)
    assert p.describe_hardware_error(0x24) == "overload, overheating"
    assert p.describe_hardware_error(0) == "none"
    assert p.describe_error(0x87) == "access error, alert"


def test_control_table_from_the_sdk_file():
    table = ct.load_control_table(1020)
    assert table.name == "XM430-W350" and table.file == "xm430_w350.model"
    assert table.items["Goal Current"] == (102, 2) and table.items["Present Position"] == (132, 4)
    assert table.items["Bus Watchdog"] == (98, 1) and table.item("Indirect Data 56") == (661, 1)
    assert table.units["Present Velocity"] == (0.0239691227, "rad/s", True)
    assert table.position_unit_rad == pytest.approx(2 * math.pi / 4096, rel=1e-12)
    assert table.velocity_unit == 0.0239691227 and table.current_unit_a == 2.69e-3
    assert table.zero_position_value == 2048 and table.is_signed("Present Position")
    assert table.address(next(iter(table.defaults))) == 0
    assert all(
        table.item(name) for name in table.read_only | set(table.defaults) | set(table.ranges)
    )  # every fact names an item
    other = ct.load_control_table(1060)  # XL430-W250: known to the SDK, no e-Manual facts here
    assert not other.supported and other.current_unit_a is None and other.items["Goal Position"] == (116, 4)
    with pytest.raises(UserError, match=r"unknown Dynamixel model number 9999.*1020 \(xm430_w350\)"):
        ct.load_control_table(9999)


def test_control_table_without_the_sdk(monkeypatch):
    import importlib.resources

    def missing(name):
        raise ModuleNotFoundError(name)

    ct.known_models.cache_clear()
    ct.load_control_table.cache_clear()
    monkeypatch.setattr(importlib.resources, "files", missing)
    try:
        with pytest.raises(UserError, match=r"needs the hardware extra: pip install -e '\.\[hardware\]'"):
            ct.load_control_table(1020)
    finally:
        monkeypatch.undo()
        ct.known_models.cache_clear()
        ct.load_control_table.cache_clear()


class _Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_servo_rules():
    clock = _Clock()
    servo = EmulatedServo(5, clock=clock)
    assert servo.peek("Model Number") == 1020 and servo.peek("Current Limit") == 1193 and servo.peek("Shutdown") == 52
    assert (servo.servo_id, servo.firmware, servo.operating_mode, servo.status_return_level) == (5, 46, 3, 2)
    assert servo.read(14, 1) == (p.ACCESS, b"") and servo.read(661, 2) == (p.ACCESS, b"")
    assert servo.read(0, 2) == (0, p.encode(1020, 2)) and servo.read(64, 7)[0] == 0  # gaps inside read as 0
    assert servo.write(0, p.encode(1, 2)) == p.ACCESS  # read-only
    assert servo.write(66, b"\x00") == p.ACCESS  # undefined
    assert servo.write(102, b"\x00") == p.DATA_LENGTH  # half an item
    assert servo.write(11, b"\x02") == p.DATA_RANGE  # no operating mode 2
    assert servo.write(11, b"\x00") == 0 and servo.write(64, b"\x01") == 0
    assert servo.write(11, b"\x03") == p.ACCESS and servo.operating_mode == 0  # EEPROM locked by torque
    assert servo.write(102, p.encode(-1194, 2)) == p.DATA_RANGE and servo.goal_current == 1193  # not applied
    assert servo.write(100, p.encode(885, 2) + p.encode(-1193, 2)) == 0 and servo.effective_current == -1193
    # Reg Write / Action.
    assert servo.action() == p.INSTRUCTION
    assert servo.reg_write(102, p.encode(7, 2)) == 0 and servo.peek("Registered Instruction") == 1
    assert servo.goal_current == -1193 and servo.action() == 0 and servo.goal_current == 7
    # Watchdog: off while torque is off, trips on a gap between packets, cleared by writing 0.
    servo.write(64, b"\x00")
    servo.write(98, b"\x02")
    clock.t += 1.0
    servo.note_packet()
    assert not servo.watchdog_tripped
    servo.write(64, b"\x01")
    clock.t += 0.039
    servo.note_packet()
    assert not servo.watchdog_tripped and servo.effective_current == 7
    clock.t += 0.041
    assert servo.watchdog_tripped and servo.effective_current == 0 and servo.peek("Bus Watchdog") == -1 & 0xFF
    assert servo.write(102, p.encode(0, 2)) == p.DATA_RANGE and servo.write(98, b"\x05") == p.DATA_RANGE
    assert servo.write(98, b"\x00") == 0 and servo.write(102, p.encode(0, 2)) == 0 and servo.torque_enabled
    # A hardware error outside Shutdown only alerts; one inside turns torque off until reboot.
    servo.raise_hardware_error(0)
    assert servo.torque_enabled and servo.hardware_error == 1
    servo.raise_hardware_error(2)
    assert not servo.torque_enabled and servo.write(64, b"\x01") == p.RESULT_FAIL
    servo.reboot()
    assert servo.hardware_error == 0 and servo.operating_mode == 0 and servo.write(64, b"\x01") == 0
    # A mode change resets Goal Current to the limit.
    servo.write(64, b"\x00")
    servo.write(102, p.encode(3, 2))
    servo.write(11, b"\x05")
    assert servo.goal_current == 1193
    clock.t += 1.5
    assert servo.read(120, 2) == (0, p.encode(1500, 2))  # Realtime Tick: ms since boot


def test_bus_replies():
    servos = [EmulatedServo(i) for i in (3, 1, 2)]
    bus = EmulatedBus(servos)
    replies = p.parse_packets(bus.handle(p.Packet(p.BROADCAST_ID, p.PING)))
    assert [(r.id, r.params) for r in replies] == [(i, b"\xfc\x03\x2e") for i in (1, 2, 3)]
    assert bus.handle(p.Packet(9, p.PING)) == b""  # an ID the bus does not have
    assert bus.handle(p.Packet(1, 0x77)) == p.status_packet(1, p.INSTRUCTION)
    servos[1].poke("Status Return Level", 1)
    assert bus.handle(p.Packet(1, p.WRITE, b"\x41\x00\x01")) == b"" and servos[1].peek("LED") == 1
    assert bus.handle(p.Packet(1, p.READ, b"\x41\x00\x01\x00")) == p.status_packet(1, 0, b"\x01")
    assert bus.handle(p.Packet(1, p.PING)) != b""
    servos[1].poke("Status Return Level", 0)
    assert bus.handle(p.Packet(1, p.READ, b"\x41\x00\x01\x00")) == b""
    # Bulk write and read, fast bulk read, and the goal-current counter (once per packet).
    params = b"\x03\x66\x00\x02\x00" + p.encode(-5, 2) + b"\x02\x41\x00\x01\x00\x01"
    assert bus.handle(p.Packet(p.BROADCAST_ID, p.BULK_WRITE, params)) == b""
    assert servos[0].goal_current == -5 and servos[2].peek("LED") == 1 and bus.stats.goal_current_writes == 1
    sync = b"\x66\x00\x02\x00" + b"\x03" + p.encode(1, 2) + b"\x02" + p.encode(2, 2)
    bus.handle(p.Packet(p.BROADCAST_ID, p.SYNC_WRITE, sync))
    assert (servos[0].goal_current, servos[2].goal_current, bus.stats.goal_current_writes) == (1, 2, 2)
    bulk = b"\x03\x66\x00\x02\x00\x02\x41\x00\x01\x00"
    out = p.parse_packets(bus.handle(p.Packet(p.BROADCAST_ID, p.BULK_READ, bulk)))
    assert [(r.id, r.params) for r in out] == [(3, p.encode(1, 2)), (2, b"\x01")]
    (fast,) = p.parse_packets(bus.handle(p.Packet(p.BROADCAST_ID, p.FAST_BULK_READ, bulk)))
    assert p.split_fast_status(fast, [2, 1]) == [(0, 3, p.encode(1, 2)), (0, 2, b"\x01")]
    # Periodic faults: every 2nd status packet dropped, every 3rd corrupted.
    bus.inject(drop_every=2, corrupt_every=3)
    sent = [bus.handle(p.Packet(3, p.PING)) for _ in range(6)]
    assert [len(s) > 0 for s in sent] == [True, False, True, False, True, False]
    assert isinstance(p.parse_packets(sent[2])[0], p.CorruptPacket) and bus.stats.corrupted_out == 1
    bus.inject()
    assert bus.feed(sent[2] + sent[0][:5]) == b"" and bus.stats.corrupt_in == 1
    assert bus.feed(sent[0][5:]) == b"" and bus.stats.packets == 17  # a status packet is not an instruction


# ---------------------------------------------------------------------------------------------------
# The real SDK over a pty.

IDS = (11, 12, 13, 14, 15)


@pytest.fixture
def line(monkeypatch):
    """The real SDK's port and packet handler on a pty, an emulated bus of servos 11..15 served in a thread.

    The SDK's receive timeout is 2 × LATENCY_TIMER + 2 ms (its module constant, read on every call).
    It is raised from 16 to 25 ms (monkeypatch restores it): the serving thread shares the GIL with
    the SDK's polling loop, and on a loaded two-core host an answer took longer than the 18 ms an
    8 ms timer gave (a spurious COMM_RX_TIMEOUT); the tests' deliberate timeouts cost 52 ms each.
    """
    monkeypatch.setattr(sdk.port_handler, "LATENCY_TIMER", 25)
    servos = [EmulatedServo(i) for i in IDS]
    bus = EmulatedBus(servos)
    endpoint = PtyEndpoint()
    stop = threading.Event()

    def run():
        while not stop.is_set():
            serve([(endpoint, bus)], 0.005)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    port = sdk.PortHandler(endpoint.name)
    assert port.openPort()
    try:
        yield port, sdk.PacketHandler(2.0), bus, servos, endpoint
    finally:
        port.closePort()
        stop.set()
        thread.join()
        endpoint.close()


def _signed(value: int, size: int) -> int:
    return p.decode(p.encode(value, size), signed=True)


def test_sdk_ping_read_write(line):
    port, ph, bus, servos, endpoint = line
    assert endpoint.baud_rate() == 1_000_000
    assert ph.ping(port, 11) == (1020, sdk.COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 12, 0) == (1020, sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 12, 6) == (46, sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 99, 6)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.write1ByteTxRx(port, 11, 11, 0) == (sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 11, 64, 1) == (sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 11, 11, 3) == (sdk.COMM_SUCCESS, p.ACCESS) and servos[0].operating_mode == 0
    servos[0].set_present(0x00FDFFFF, 0, 0)  # a status packet that needs stuffing
    assert ph.read4ByteTxRx(port, 11, 132) == (0x00FDFFFF, sdk.COMM_SUCCESS, 0)
    found, result = ph.broadcastPing(port)
    assert result == sdk.COMM_SUCCESS and found == {i: [1020, 46] for i in IDS}


def test_sdk_sync_write_and_sync_reads(line):
    port, ph, bus, servos, _ = line
    goals = dict(zip(IDS, (-100, 50, 0, 1193, -1193), strict=True))
    writer = sdk.GroupSyncWrite(port, ph, 102, 2)
    for servo_id, goal in goals.items():
        assert writer.addParam(servo_id, list(p.encode(goal, 2)))
    assert writer.txPacket() == sdk.COMM_SUCCESS
    for servo_id, goal in goals.items():
        value, result, error = ph.read2ByteTxRx(port, servo_id, 102)
        assert (_signed(value, 2), result, error) == (goal, sdk.COMM_SUCCESS, 0)
    assert bus.stats.goal_current_writes == 1
    present = {i: (2048 - 300 * k, -5 + 3 * k, -269 + 100 * k) for k, i in enumerate(IDS)}
    for servo in servos:
        servo.set_present(*present[servo.servo_id])
    reader = sdk.GroupSyncRead(port, ph, 126, 10)
    for servo_id in IDS:
        assert reader.addParam(servo_id)
    for read in (reader.txRxPacket, reader.fastSyncRead):
        assert read() == sdk.COMM_SUCCESS
        for servo_id, (position, velocity, current) in present.items():
            assert _signed(reader.getData(servo_id, 126, 2), 2) == current
            assert _signed(reader.getData(servo_id, 128, 4), 4) == velocity
            assert _signed(reader.getData(servo_id, 132, 4), 4) == position
    for old in (servos[2:3], servos):  # Fast Sync Read needs firmware 45: one old servo, or all of them
        for servo in old:
            servo.poke("Firmware Version", 44)
        assert reader.fastSyncRead() == sdk.COMM_RX_TIMEOUT and not reader.isAvailable(11, 126, 2)
        assert reader.txRxPacket() == sdk.COMM_SUCCESS  # the plain Sync Read still works


def test_sdk_watchdog(line):
    port, ph, bus, servos, _ = line
    servo = servos[0]
    assert ph.write1ByteTxRx(port, 11, 11, 0) == (sdk.COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 11, 102, 0) == (sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 11, 64, 1) == (sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 11, 98, 2) == (sdk.COMM_SUCCESS, 0)  # 40 ms
    time.sleep(0.06)
    assert ph.read1ByteTxRx(port, 11, 98) == (255, sdk.COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 11, 102, 100) == (sdk.COMM_SUCCESS, p.DATA_RANGE)
    assert servo.watchdog_tripped and servo.effective_current == 0 and servo.torque_enabled
    assert ph.write1ByteTxRx(port, 11, 98, 0) == (sdk.COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 11, 102, 100) == (sdk.COMM_SUCCESS, 0)
    assert servo.effective_current == 100


def test_sdk_overload_and_reboot(line):
    port, ph, bus, servos, _ = line
    assert ph.write1ByteTxRx(port, 13, 64, 1) == (sdk.COMM_SUCCESS, 0)
    servos[2].raise_hardware_error(5)
    assert not servos[2].torque_enabled
    assert ph.read1ByteTxRx(port, 13, 64) == (0, sdk.COMM_SUCCESS, p.ALERT)
    assert ph.read1ByteTxRx(port, 13, 70) == (0x20, sdk.COMM_SUCCESS, p.ALERT)
    assert ph.write1ByteTxRx(port, 13, 64, 1) == (sdk.COMM_SUCCESS, p.ALERT | p.RESULT_FAIL)
    assert ph.reboot(port, 13) == (sdk.COMM_SUCCESS, p.ALERT)  # the status goes out before the reboot
    assert ph.read1ByteTxRx(port, 13, 70) == (0, sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 13, 64, 1) == (sdk.COMM_SUCCESS, 0)


def test_sdk_injected_faults(line):
    port, ph, bus, _, _ = line
    bus.inject(drop_status=1)
    assert ph.read2ByteTxRx(port, 14, 0)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.read2ByteTxRx(port, 14, 0) == (1020, sdk.COMM_SUCCESS, 0)
    bus.inject(corrupt_status=1)
    assert ph.read2ByteTxRx(port, 14, 0)[1] == sdk.COMM_RX_CORRUPT
    assert ph.read2ByteTxRx(port, 14, 0) == (1020, sdk.COMM_SUCCESS, 0)
    reader = sdk.GroupSyncRead(port, ph, 126, 2)
    for servo_id in IDS:
        reader.addParam(servo_id)
    bus.inject(drop_status=1)
    assert reader.txRxPacket() == sdk.COMM_RX_TIMEOUT  # one servo's packet lost fails the group
    assert reader.txRxPacket() == sdk.COMM_SUCCESS
    assert (bus.stats.dropped_out, bus.stats.corrupted_out, bus.stats.corrupt_in) == (2, 1, 0)


def test_sdk_baud_rate_matching(line):
    port, ph, bus, servos, endpoint = line
    bus.match_baud = True  # the servos are at their default Baud Rate 1 (57600)
    assert ph.ping(port, 11)[1] == sdk.COMM_RX_TIMEOUT
    assert port.setBaudRate(57600) and ph.ping(port, 11) == (1020, sdk.COMM_SUCCESS, 0)
    assert endpoint.baud_rate() == 57600


def test_serve_replies_only_to_whole_packets():
    endpoints = [PtyEndpoint(), PtyEndpoint()]
    buses = [EmulatedBus([EmulatedServo(1)]), EmulatedBus([EmulatedServo(2)])]
    client = os.open(endpoints[1].name, os.O_RDWR | os.O_NOCTTY)
    try:
        tty.setraw(client)
        ping = p.instruction_packet(2, p.PING)
        os.write(client, ping[:6])
        assert serve(list(zip(endpoints, buses, strict=True)), 0.2) == [] and buses[1].stats.replies == 0
        os.write(client, ping[6:])
        assert serve(list(zip(endpoints, buses, strict=True)), 0.2) == [1]
        time.sleep(0.01)
        assert os.read(client, 100) == p.status_packet(2, 0, b"\xfc\x03\x2e")
        assert serve(list(zip(endpoints, buses, strict=True)), 0.0) == []
    finally:
        os.close(client)
        for endpoint in endpoints:
            endpoint.close()


def test_the_receive_timeout_follows_the_loop():
    """Set-up waits as the SDK would; a paced loop's period cuts it to the adapter's latency; an
    unpaced (lockstep) loop, which keeps no period, waits out a slow emulator."""
    from biact_drake.hardware.bus import PATIENT_LATENCY_MS, UNPACED_PATIENCE_MS, _TimedPort

    port = _TimedPort("/dev/null", latency_timer_ms=1.0)  # never opened: the timeout is arithmetic
    port.setPacketTimeout(10)
    assert port.packet_timeout == pytest.approx(port.tx_time_per_byte * 10 + 2 * PATIENT_LATENCY_MS + 2.0)
    port.deadline = time.perf_counter() + 0.010
    port.setPacketTimeout(10)
    assert port.packet_timeout == pytest.approx(port.tx_time_per_byte * 10 + 2.5)
    port.deadline = math.inf
    port.setPacketTimeout(10)
    assert port.packet_timeout == UNPACED_PATIENCE_MS > 2 * PATIENT_LATENCY_MS + 2.0
