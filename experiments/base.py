"""What every protocol runs on: a :class:`Session` over an opened :class:`drivers.Rig`.

A protocol reads the analog stream in blocks through ``session.read()`` and acts
between blocks (``session.set_output``). The session is the one place where
samples and commands cross: it records blocks and events into a sink (the run
file), reports progress, and carries the operator's stop requests. Protocols see
only the driver Protocols and the session, never a backend.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from drivers.errors import WiringError
from drivers.protocols import Rig, SupportsTrueStates
from drivers.rigs.arm import ArmManualSettings
from drivers.rigs.motor import RUNOUT_FIGURES_S, MotorManualSettings

#: what a protocol asks the operator (or the simulated rig) to set by hand
ManualSettings = MotorManualSettings | ArmManualSettings


class Abort(Exception):
    """Stop now: the rig has been put in its safe state (second Ctrl-C, SIGTERM)."""


class Experiment(Protocol):
    """A protocol: what it needs set by hand, and its run over a :class:`Session`."""

    @property
    def protocol(self) -> str: ...

    @property
    def rig(self) -> str: ...

    def manual_settings(self) -> ManualSettings: ...

    def run(self, s: "Session") -> None: ...


class RecordSink(Protocol):
    """Where a session records: the run-file writer implements it."""

    def append_block(self, data: np.ndarray, sim_states: dict | None = None) -> None: ...

    def append_event(self, t_s: float, kind: str, detail: str = "") -> None: ...


class MemorySink:
    """A :class:`RecordSink` in memory (benchmarks, tests): ``blocks`` (copies, volts) and
    ``events`` as ``(t_s, kind, detail)``."""

    def __init__(self) -> None:
        self.blocks: list[np.ndarray] = []
        self.events: list[tuple[float, str, str]] = []

    def append_block(self, data: np.ndarray, sim_states: dict | None = None) -> None:
        self.blocks.append(data.copy())

    def append_event(self, t_s: float, kind: str, detail: str = "") -> None:
        self.events.append((t_s, kind, detail))

    def event_times(self, kind: str) -> np.ndarray:
        return np.array([t for t, k, _ in self.events if k == kind])


@dataclass
class Block:
    """One block of the stream: ``data[i]`` holds role ``roles[i]`` in volts."""

    data: np.ndarray
    first_sample: int
    sample_rate_hz: float
    sim_states: dict | None = None

    @property
    def n(self) -> int:
        return self.data.shape[1]

    @property
    def t0_s(self) -> float:
        return self.first_sample / self.sample_rate_hz

    def copy(self) -> "Block":
        states = {k: v.copy() for k, v in self.sim_states.items()} if self.sim_states else None
        return Block(self.data.copy(), self.first_sample, self.sample_rate_hz, states)


@dataclass
class Progress:
    phase: str
    t_s: float
    speed_rpm: float | None = None
    extra: dict = field(default_factory=dict)


class Session:
    """A protocol's handle on the rig, the record and the operator."""

    def __init__(self, rig: Rig, sink: RecordSink, progress: Callable[[Progress], None] | None = None):
        self.rig = rig
        self.sink = sink
        self.progress = progress or (lambda p: None)
        self.roles = rig.analog.roles
        self.rate = rig.analog.sample_rate_hz
        self.block_samples = rig.wiring.block_samples
        self.rpm_per_volt = rig.wiring.rpm_per_volt
        self._buffer = np.empty((len(self.roles), self.block_samples))
        #: a block later than this is a stalled device
        self.read_timeout_s = max(2.0, 10 * self.block_samples / self.rate)
        self._true = rig if isinstance(rig, SupportsTrueStates) else None
        #: stream sample that is sample 0 of the record
        self.record_origin = 0
        self.recorded = 0
        self.phase = "idle"
        self.stop_requested = False
        self.abort_requested = False
        self.abort_reason = ""
        #: why the experiment was not done (None: it was); the run is then ``failed``
        self.failure: str | None = None
        #: the phase the first stop request came in (None: no stop requested)
        self.stop_phase: str | None = None
        self.last_speed_rpm: float | None = None

    # -- time
    @property
    def samples(self) -> int:
        """Samples read from the stream so far."""
        return self.rig.analog.samples_read

    @property
    def t_s(self) -> float:
        """Now, on the record's clock (sample 0 of the record is t = 0)."""
        return (self.samples - self.record_origin) / self.rate

    # -- the stream
    def start(self) -> None:
        self.rig.analog.start()

    def read(self, record: bool = True) -> Block:
        """The next block (a reused buffer: ``.copy()`` what you keep). Recorded unless told."""
        self._check_abort()
        first = self.samples
        self.rig.analog.read_into(self._buffer, timeout_s=self.read_timeout_s)
        states = self._true.true_states() if self._true is not None else None
        block = Block(self._buffer, first, self.rate, states)
        self._check_abort()
        if record:
            self.record(block)
        speed = self.speed_rpm(block)
        if speed is not None:
            self.last_speed_rpm = float(speed[-min(len(speed), 470):].mean())
        self.progress(Progress(self.phase, self.t_s, self.last_speed_rpm))
        return block

    def record(self, block: Block) -> None:
        if self.recorded == 0:
            self.record_origin = block.first_sample
        self.sink.append_block(block.data, block.sim_states)
        self.recorded += block.n

    def speed_rpm(self, block: Block) -> np.ndarray | None:
        """The tacho row of a block in rpm (``n = k_n U``), or None if no tacho is wired."""
        if "tacho" not in self.roles:
            return None
        return block.data[self.roles.index("tacho")] * self.rpm_per_volt

    def tacho_rpm(self, block: Block) -> np.ndarray:
        """The tacho row of a block in rpm, for a protocol that cannot run without it."""
        speed = self.speed_rpm(block)
        if speed is None:
            raise WiringError(f"this protocol needs the tacho; wired analog inputs: {', '.join(self.roles) or 'none'}")
        return speed

    def physical(self, block: Block, role: str) -> np.ndarray:
        """A role's row of a block in physical units (``scale * volts + offset`` of its channel)."""
        return self.rig.wiring.channels[role].physical(block.data[self.roles.index(role)])

    def read_for(self, duration_s: float, *, until: Callable[[], bool] | None = None,
                 record: bool = True) -> None:
        """Read blocks for ``duration_s`` (stream time), or until ``until()`` is true."""
        end = self.samples + int(round(duration_s * self.rate))
        while self.samples < end:
            if until is not None and until():
                return
            self.read(record=record)

    def read_runout(self, duration_s: float) -> None:
        """Record the run-out after a switch-off for ``duration_s``. A stop requested during
        it (a first Ctrl-C) ends it once it holds its figures (:data:`RUNOUT_FIGURES_S`),
        not before; one requested before it (the reason of the switch-off) leaves it whole;
        an abort ends it at once."""
        whole = min(duration_s, RUNOUT_FIGURES_S)
        self.read_for(whole)
        self.read_for(duration_s - whole, until=lambda: self.stop_phase == "run-out")

    # -- outputs and events
    def set_output(self, role: str, value: bool, kind: str | None = None, detail: str = "") -> None:
        """Write a digital output now, and record it as an event of ``kind``."""
        self._check_abort()
        self.rig.outputs.write(role, value)
        self.event(kind or "output", detail or f"{role}={'on' if value else 'off'}")

    def event(self, kind: str, detail: str = "", t_s: float | None = None) -> None:
        self.sink.append_event(self.t_s if t_s is None else t_s, kind, detail)

    def enter(self, phase: str) -> None:
        self.phase = phase
        self.event("phase", phase)
        self.progress(Progress(phase, self.t_s, self.last_speed_rpm))

    # -- the operator
    def request_stop(self) -> None:
        """First Ctrl-C: end the experiment gracefully (the protocol decides how)."""
        if not self.stop_requested:
            self.stop_phase = self.phase
        self.stop_requested = True

    def fail(self, reason: str) -> None:
        """The experiment was not done (no release, no start, no steady state): say why.

        The protocol still ends the way it always does (switch-off, run-out), so the
        file holds what happened; the run is recorded as ``failed`` with this reason."""
        if self.failure is None:
            self.failure = reason

    def request_abort(self, reason: str = "aborted by the operator", *, elsewhere: bool = False) -> None:
        """Second Ctrl-C: safe state now; the protocol stops at the next block. From another
        thread than the run's (``elsewhere``) only the request: the run's own thread puts the
        rig in its safe state at the next block, as it ends."""
        self.abort_requested = True
        self.abort_reason = reason
        if not elsewhere:
            self.rig.outputs.safe_state()

    def _check_abort(self) -> None:
        if self.abort_requested:
            raise Abort(self.abort_reason)


def steady(means: list[float], tolerance: float, min_rpm: float = 30.0) -> bool:
    """True when the last block means agree within ``tolerance`` (relative) above ``min_rpm``."""
    if len(means) < 2:
        return False
    m = float(np.mean(means))
    return m > min_rpm and (max(means) - min(means)) <= tolerance * m and math.isfinite(m)


class SteadyDetector:
    """The steady state as the lab sees it: the means of the last two windows agree.

    Fed one block mean at a time (blocks of ``block_s``). Each window is at least
    ``window_s`` long and at least ``revolutions`` turns at the current speed (so the
    ripple, two switchings per turn, averages out whatever the speed), in whole
    blocks; steady when the two latest consecutive windows' means agree within
    ``tolerance`` of their mean (relative, so it holds for any calibration of the
    motor), above ``min_rpm``. Single blocks are never compared: a 0.1 s block holds
    a fraction of a turn at low speed, and its mean swings with the ripple.
    """

    def __init__(self, block_s: float, tolerance: float = 0.01, window_s: float = 0.5,
                 revolutions: float = 3.0, min_rpm: float = 30.0):
        self.block_s = block_s
        self.tolerance = tolerance
        self.window_s = window_s
        self.revolutions = revolutions
        self.min_rpm = min_rpm
        self.means: list[float] = []
        self.last: tuple[float, float] | None = None

    def window_blocks(self, speed_rpm: float) -> int:
        turns_s = self.revolutions * 60.0 / abs(speed_rpm) if abs(speed_rpm) > self.min_rpm else 0.0
        return max(1, int(math.ceil(max(self.window_s, turns_s) / self.block_s - 1e-9)))

    def add(self, block_mean_rpm: float) -> bool:
        """Add a block's mean speed; True once the speed is steady."""
        self.means.append(float(block_mean_rpm))
        k = self.window_blocks(float(np.mean(self.means[-max(1, int(round(self.window_s / self.block_s))):])))
        if len(self.means) < 2 * k:
            return False
        m1 = float(np.mean(self.means[-2 * k:-k]))
        m2 = float(np.mean(self.means[-k:]))
        self.last = (m1, m2)
        return steady([m1, m2], self.tolerance, self.min_rpm)

