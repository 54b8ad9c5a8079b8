"""The real-time control loop: each period it reads the bus, advances the controller diagram by
one period and writes the bus.

Drake's simulator paced at real time is not a control loop (it sleeps when it is ahead and
silently runs slow when it is behind); this loop owns the clock instead. Period k is scheduled at
``start + k·T``:

1. wait for it (sleep, then spin for the last fraction of a millisecond);
2. read every arm (:meth:`ArmDriver.read`, retried within the period); without a good reading
   the step is *held*: the controller does not step on a stale or wrong value, the servos keep
   their last current (re-sent, so the watchdog stays fed), and the step is counted; after
   ``max_held_steps`` in a row the run stops;
3. write the readings into the arms' :class:`HardwareArm` systems and advance the diagram to
   ``(k+1)·T``: the observers' and the law's updates at ``k·T`` see this period's angles;
4. send each arm its current (kept in the joint limits and clamped).

It measures what it achieved: each period's start lag behind its schedule (jitter) and the time
between starts, as percentiles. If the loop cannot keep the rate (more than
``max_late_fraction`` of the periods of a ``check_periods`` window start over half a period late
on the fixed schedule: a loop that is slow falls further behind it, so it is caught),
it stops and says so, rather than run a controller tuned for T at some other rate; a lower
rate is a config value (``StationConfig.control_period``, which the filters follow). A gap
longer than the servos' Bus Watchdog (the loop stalled) stops the run too: the servos have
already stopped themselves.

``paced=False`` runs the periods back to back, for the emulator's lockstep mode only (simulated
time then advances one period per cycle, whatever the machine's speed); the CLI allows it on
pseudo-terminals alone, never on a real adapter.
"""

from __future__ import annotations

import collections
import dataclasses as dc
import math
import time
from collections.abc import Callable

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram

from biact_drake.hardware.arm import ArmDriver, HardwareArm, JointLimitError
from biact_drake.hardware.bus import HardwareFault
from biact_drake.hardware.config import HardwareConfig

# The last this long of a wait is spun, not slept (the OS's sleep overshoots by ~0.1 ms).
SPIN_S = 3e-4


class LoopStopped(RuntimeError):
    """The loop stopped before its end, for the reason given (the arms' torque is then off)."""


@dc.dataclass
class LoopStats:
    """What a run achieved: the counts, and the timing as percentiles (ms)."""

    periods: int = 0
    held_steps: int = 0
    max_consecutive_held: int = 0
    late_periods: int = 0
    lag_ms: dict = dc.field(default_factory=dict)
    period_ms: dict = dc.field(default_factory=dict)
    cycle_ms: dict = dc.field(default_factory=dict)
    loop_hz: float = 0.0
    wall_seconds: float = 0.0
    stop_reason: str | None = None

    def as_dict(self) -> dict:
        return dc.asdict(self)


def percentiles(values) -> dict:
    values = np.asarray(values, dtype=float) * 1e3
    if values.size == 0:
        return {}
    p50, p95, p99 = np.percentile(values, [50, 95, 99])
    return {
        "p50": round(float(p50), 4),
        "p95": round(float(p95), 4),
        "p99": round(float(p99), 4),
        "max": round(float(values.max()), 4),
    }


class RealTimeLoop:
    """Runs ``diagram`` (the controller, with one :class:`HardwareArm` per arm) against the arms'
    drivers, by role. ``on_step(context)``, if given, is called after each controller step."""

    def __init__(
        self,
        diagram: Diagram,
        arms: dict[str, tuple[HardwareArm, ArmDriver]],
        period: float,
        config: HardwareConfig,
        *,
        paced: bool = True,
        watchdog_s: float | None = None,
        on_step: Callable | None = None,
    ):
        self.diagram, self.arms, self.period, self.config, self.paced = diagram, arms, period, config, paced
        self.watchdog_s = config.watchdog_ms / 1e3 if watchdog_s is None else watchdog_s
        self.on_step = on_step
        self.simulator = Simulator(diagram)
        self.context = self.simulator.get_mutable_context()
        self.stats = LoopStats()
        self._sub = {role: system.GetMyMutableContextFromRoot(self.context) for role, (system, _) in arms.items()}

    def check_rate(self) -> dict:
        """Before the torque is on: times ``check_periods`` bus cycles (every arm read, zero current
        written: with the torque off it moves nothing) and refuses, with :class:`LoopStopped`, a
        rate the bus cannot serve (a cycle's p95 over 80 % of the period, the rest being the
        controller's). Returns the cycle's percentiles (ms)."""
        cycles = []
        for _ in range(self.config.check_periods):
            start = time.perf_counter()
            for _, driver in self.arms.values():
                if driver.read(None) is None:
                    raise LoopStopped(f"the {driver.label} bus gives no good reading (see bus counters)")
                driver.hold()
            cycles.append(time.perf_counter() - start)
        figures = percentiles(cycles)
        if figures["p95"] > 0.8e3 * self.period:
            raise LoopStopped(
                f"the bus cannot keep {1 / self.period:.0f} Hz: reading and writing the arms takes "
                f"{figures['p95']:.2f} ms (p95) of the {self.period * 1e3:.2f} ms period; set a lower rate (--rate) "
                f"or speed up the bus (latency timer 1 ms, baud rate)"
            )
        return figures

    def run(self, duration: float, readings: dict) -> LoopStats:
        """Runs ``duration`` seconds from the arms' start ``readings`` (by role). Returns the stats;
        a stop before the end (a fault, a limit, the rate, a stall) sets ``stop_reason`` and
        raises nothing: the caller switches the torque off either way."""
        for role, (system, _) in self.arms.items():
            system.set_reading(self._sub[role], readings[role])
        self.simulator.Initialize()
        steps = int(round(duration / self.period))
        lags, starts, cycles = [], [], []
        late_window: collections.deque[bool] = collections.deque(maxlen=self.config.check_periods)
        consecutive_held = 0
        last = dict(readings)
        t0 = time.perf_counter()
        k = 0
        try:
            while k < steps:
                scheduled = t0 + k * self.period
                if self.paced:
                    _wait_until(scheduled)
                start = time.perf_counter()
                if self.paced and starts and start - starts[-1] > self.watchdog_s:
                    raise LoopStopped(
                        f"the loop stalled for {(start - starts[-1]) * 1e3:.0f} ms, longer than the servos' "
                        f"{self.watchdog_s * 1e3:.0f} ms Bus Watchdog: they have stopped themselves"
                    )
                lag = start - scheduled if self.paced else 0.0
                starts.append(start)
                lags.append(lag)
                deadline = start + 0.8 * self.period if self.paced else math.inf
                current = {role: driver.read(deadline) for role, (_, driver) in self.arms.items()}
                if any(reading is None for reading in current.values()):
                    lost = [role for role, reading in current.items() if reading is None]
                    for _, driver in self.arms.values():
                        driver.hold()
                    consecutive_held += 1
                    self.stats.held_steps += 1
                    self.stats.max_consecutive_held = max(self.stats.max_consecutive_held, consecutive_held)
                    if consecutive_held > self.config.max_held_steps:
                        raise LoopStopped(
                            f"no good reading from the {' and '.join(lost)} bus for {consecutive_held} periods in a row "
                            f"(lost or corrupt status packets: see bus counters)"
                        )
                else:
                    consecutive_held = 0
                    for role, (system, _) in self.arms.items():
                        system.set_reading(self._sub[role], current[role])
                    self.simulator.AdvanceTo(self.context.get_time() + self.period)
                    for role, (system, driver) in self.arms.items():
                        driver.command(system.command(self._sub[role]), current[role])
                    last = current
                    if self.on_step is not None:
                        self.on_step(self.context)
                end = time.perf_counter()
                cycles.append(end - start)
                k += 1
                if self.paced:
                    late = lag > 0.5 * self.period
                    late_window.append(late)
                    self.stats.late_periods += int(late)
                    if len(late_window) == late_window.maxlen and np.mean(late_window) > self.config.max_late_fraction:
                        raise LoopStopped(
                            f"the loop cannot keep {1 / self.period:.0f} Hz: {np.mean(late_window):.0%} of the last "
                            f"{late_window.maxlen} periods started over half a period late (cycle p95 "
                            f"{np.percentile(cycles[-late_window.maxlen :], 95) * 1e3:.2f} ms); set a lower rate "
                            f"(--rate) or speed up the bus (latency timer, baud rate)"
                        )
        except (LoopStopped, HardwareFault, JointLimitError) as stop:
            self.stats.stop_reason = str(stop)
        except KeyboardInterrupt:  # Ctrl-C, or SIGTERM through the CLI: a clean stop, data kept
            self.stats.stop_reason = "interrupted"
        finally:
            wall = time.perf_counter() - starts[0] if starts else 0.0
            self.stats.periods = k
            self.stats.wall_seconds = round(wall, 4)
            self.stats.lag_ms = percentiles(lags)
            self.stats.period_ms = percentiles(np.diff(starts))
            self.stats.cycle_ms = percentiles(cycles)
            self.stats.loop_hz = round((len(starts) - 1) / (starts[-1] - starts[0]), 2) if len(starts) > 1 else 0.0
        self.last_readings = last
        return self.stats


def _wait_until(when: float) -> None:
    remaining = when - time.perf_counter()
    if remaining > SPIN_S:
        time.sleep(remaining - SPIN_S)
    while time.perf_counter() < when:
        pass
