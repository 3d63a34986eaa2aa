"""pytest fixtures that start the twins in-process: ``sim``, ``make_sim``, ``sim_world``, ``pc``.

Register with ``pytest_plugins = ["tunnelbot.hil_mocks.pytest_plugin"]`` in a conftest.py.

* ``make_sim(**kw)`` builds and starts a :class:`~.simulation.Simulation` (keyword arguments
  that name a :class:`~.sim_config.SimConfig` field override it; the rest go to Simulation;
  ``start=False`` only opens it). Every simulation it made is stopped after the test; each
  gets its own pty, its own random CAN multicast group and a ground-truth file in tmp_path.
* ``sim``: one started simulation with the defaults (real time, default world).
* ``sim_world``: the default tunnel world, built once per session (building one takes ~1 s).
* ``pc``: a :class:`ProtocolClient` on ``sim``'s serial port, with the link open (HELLO answered)
  and heartbeats running.

:class:`ProtocolClient` is the PC end of the serial protocol written from
``firmware_protocol`` and pyserial alone — deliberately not our drivers, so the twins and
the drivers are tested against the spec independently.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import serial

from ..firmware_protocol import codec
from ..firmware_protocol import messages as m

__all__ = ["ProtocolClient", "make_sim", "pc", "sim", "sim_world"]


class ProtocolClient:
    """A minimal PC side of the serial link: send frames, collect decoded ones with arrival times."""

    def __init__(self, port: str, baudrate: int = 1_000_000, *, heartbeat_period: float = 0.02) -> None:
        self.port = port
        self.baudrate = baudrate
        self.heartbeat_period = heartbeat_period
        self.decoder = codec.FrameDecoder()
        self.received: list[tuple[float, Any, int]] = []  # (time.monotonic(), msg, seq)
        self.errors: list[BaseException] = []
        self.last_heartbeat = 0.0
        self._seq = 0
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._ser: serial.Serial | None = None
        self._running = False
        self._beating = threading.Event()
        self._threads: list[threading.Thread] = []

    # -- lifecycle ---------------------------------------------------------------------
    def open(self) -> ProtocolClient:
        self._ser = serial.Serial(self.port, self.baudrate, timeout=0.005)
        self._running = True
        for target, name in ((self._read_loop, "pc-read"), (self._beat_loop, "pc-heartbeat")):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        return self

    def close(self) -> None:
        self._running = False
        for th in self._threads:
            th.join(timeout=2.0)
        self._threads.clear()
        if self._ser is not None:
            try:
                self._ser.close()
            except (OSError, serial.SerialException):
                pass
            self._ser = None

    def reopen(self, timeout: float = 5.0) -> None:
        """Open the port again after a hang-up (waits for the device to come back)."""
        self.close()
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.decoder.reset()
                self.open()
                return
            except (OSError, serial.SerialException):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.02)

    def __enter__(self) -> ProtocolClient:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._ser is not None and not self.errors

    # -- sending -----------------------------------------------------------------------
    def send(self, msg: Any) -> int:
        """Send one frame; returns its sequence number."""
        with self._lock:
            seq = self._seq
            self._seq = (self._seq + 1) & 0xFFFF
        frame = codec.encode_frame(msg, seq)
        ser = self._ser
        if ser is None:
            raise serial.SerialException("port closed")
        ser.write(frame)
        return seq

    def hello(self, timeout: float = 2.0) -> m.Hello:
        """Open the link: send HELLO and return the board's answer.

        A board HELLO with seq 0 is its boot announcement, not an answer: our HELLO went out
        before it listened, so it is said again (the board refuses motion without one).
        """
        deadline = time.monotonic() + timeout
        while True:
            mark = self.mark()
            self.send(m.Hello(board_kind=m.BoardKind.PC, board_id=0, firmware_version="test-pc", uptime=0.0))
            left = deadline - time.monotonic()
            try:  # said again every hello_retry_period: a HELLO or its answer can be lost on the line
                _, msg = self.wait_for(m.Hello, timeout=min(m.SPEC.serial.hello_retry_period, left), since=mark)
            except TimeoutError:
                if left <= m.SPEC.serial.hello_retry_period:
                    raise
                continue
            with self._lock:
                seq = next(q for _, x, q in self.received[mark:] if x is msg)
            if seq != 0:
                return msg

    def heartbeats(self, on: bool) -> float:
        """Start or stop the heartbeat thread; returns the time the last heartbeat was sent."""
        if on:
            before = self.last_heartbeat
            self._beating.set()
            deadline = time.monotonic() + 1.0
            while self.last_heartbeat == before and time.monotonic() < deadline:
                time.sleep(0.002)
            time.sleep(0.03)  # a hand-stepped simulation reads serial input only in tick(); a running one as it arrives
        else:
            self._beating.clear()
            time.sleep(0.001)
        return self.last_heartbeat

    def command(self, msg: Any, timeout: float = 1.0) -> Any:
        """Send a command and return its ACK or NACK."""
        mark = self.mark()
        seq = self.send(msg)
        _, reply = self.wait_for(
            lambda r: isinstance(r, (m.Ack, m.Nack)) and r.acked_seq == seq, timeout=timeout, since=mark
        )
        return reply

    def drive(self, left: float, right: float, flippers: tuple[float, float, float, float] = (0.0,) * 4) -> Any:
        """MOTOR_TARGETS: tracks in velocity mode, flippers in position mode; returns ACK/NACK."""
        return self.command(
            m.MotorTargets(
                track_mode=(m.ControlMode.VELOCITY, m.ControlMode.VELOCITY),
                track_velocity=(left, right),
                flipper_mode=(m.ControlMode.POSITION,) * 4,
                flipper_target=flippers,
            )
        )

    # -- receiving ---------------------------------------------------------------------
    def mark(self) -> int:
        with self._lock:
            return len(self.received)

    def messages(self, kind: type | None = None, since: int = 0) -> list[tuple[float, Any]]:
        with self._lock:
            items = self.received[since:]
        return [(t, msg) for t, msg, _ in items if kind is None or isinstance(msg, kind)]

    def wait_for(
        self, match: type | Callable[[Any], bool], timeout: float = 2.0, since: int | None = None
    ) -> tuple[float, Any]:
        """The first message from ``since`` on that is of type ``match`` (or satisfies it)."""
        pred = (lambda x: isinstance(x, match)) if isinstance(match, type) else match
        start = self.mark() if since is None else since
        deadline = time.monotonic() + timeout
        with self._cond:
            idx = start
            while True:
                while idx < len(self.received):
                    t, msg, _ = self.received[idx]
                    idx += 1
                    if pred(msg):
                        return t, msg
                left = deadline - time.monotonic()
                if left <= 0:
                    name = match.__name__ if isinstance(match, type) else "a matching message"
                    raise TimeoutError(f"no {name} from the board within {timeout:g} s")
                self._cond.wait(left)

    def telemetry(self, timeout: float = 1.0) -> m.Telemetry:
        """The next TELEMETRY frame."""
        return self.wait_for(m.Telemetry, timeout=timeout)[1]

    # -- threads -----------------------------------------------------------------------
    def _read_loop(self) -> None:
        ser = self._ser
        while self._running and ser is not None:
            try:
                data = ser.read(ser.in_waiting or 1)
            except (OSError, serial.SerialException) as err:
                self.errors.append(err)
                return
            if not data:
                continue
            now = time.monotonic()
            frames = self.decoder.feed(data)
            if frames:
                with self._cond:
                    self.received.extend((now, d.msg, d.seq) for d in frames)
                    self._cond.notify_all()

    def _beat_loop(self) -> None:
        next_t = time.monotonic()
        while self._running:
            if not self._beating.wait(0.05):
                continue
            now = time.monotonic()
            if now < next_t:
                time.sleep(min(next_t - now, 0.005))
                continue
            next_t = now + self.heartbeat_period
            try:
                if self._beating.is_set():
                    self.send(m.Heartbeat(sender_time=int(now * 1e6), echo_time=0))
                    self.last_heartbeat = now
            except (OSError, serial.SerialException) as err:
                self.errors.append(err)
                return


_WORLD_CACHE: dict[str, Any] = {}


def default_world() -> Any:
    """The default tunnel world (seed 0), built once per process."""
    if "default" not in _WORLD_CACHE:
        from .world import TunnelWorld
        from .world_config import default_world_config

        _WORLD_CACHE["default"] = TunnelWorld(default_world_config(seed=0))
    return _WORLD_CACHE["default"]


@pytest.fixture(scope="session")
def sim_world() -> Any:
    return default_world()


@pytest.fixture
def make_sim(tmp_path) -> Iterator[Callable[..., Any]]:
    from .sim_config import SimConfig
    from .simulation import Simulation

    made: list[Simulation] = []
    names = {f.name for f in dataclasses.fields(SimConfig)}

    def factory(config: SimConfig | None = None, *, start: bool = True, **kw: Any) -> Simulation:
        overrides = {k: kw.pop(k) for k in list(kw) if k in names}
        cfg = dataclasses.replace(config or SimConfig(), **overrides)
        kw.setdefault("ground_truth_path", tmp_path / f"sim{len(made)}.gt.csv")
        if "world" not in kw:
            kw["world"] = default_world()
        s = Simulation(cfg, **kw)
        made.append(s)
        return s.start() if start else s.open()

    yield factory
    for s in made:
        s.stop()


@pytest.fixture
def sim(make_sim) -> Any:
    return make_sim()


@pytest.fixture
def pc(sim) -> Iterator[ProtocolClient]:
    client = ProtocolClient(sim.serial_port, sim.config.baudrate).open()
    try:
        client.hello()
        client.heartbeats(True)
        yield client
    finally:
        client.close()
