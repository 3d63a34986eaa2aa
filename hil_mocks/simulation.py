"""The whole robot as twins: host board on a pty, three slaves on CAN, motors, vehicle, world.

::

    with Simulation(SimConfig(), seed=1) as sim:
        print(sim.serial_port, sim.can_channel)   # open these like /dev/ttyUSB0 and socketcan:can0
        ...

One thread runs the simulation in ticks of ``steps_per_tick`` physics steps (10 × 1 ms by
default). Per tick it handles the CAN bus once and then runs the fixed-step physics: slave
control loops → DC motors → tracked vehicle, with the boards' timed work (reports, telemetry,
watchdog) on every 1 ms step. In real time a tick starts every 10 ms of wall-clock time; faster
than real time (``realtime=False``) ticks run back to back (or at ``speed`` × real time).

Serial input. While the clock runs (:meth:`run`), the host twin answers the serial line as
bytes arrive, from the pty's thread (its UART interrupt): ACK / NACK / PARAM_VALUE go out at
once, a command's effect on the motors applies at the next physics step. A simulation stepped
by hand (:meth:`open` + :meth:`tick`) reads its serial input in :meth:`tick` instead, so what
a command does depends only on the tick it was sent before.

Real time. The clock follows the wall clock through one mapping ``sim = sim0 + (wall − wall0)
× speed``, used both to pace the ticks and to time-stamp the PC's heartbeats, so the watchdog
compares heartbeat arrival and its own steps on the same clock. When the machine stalls, ticks
run back to back to catch up by at most ``realtime_max_lag`` (default 20 ms, well below the
100 ms watchdog); beyond that the simulation lets its time slip behind the wall clock
(:attr:`Simulation.overruns` counts the slips, :attr:`Simulation.slipped` the seconds lost),
rather than replaying 100 ms of physics in a burst against a PC that was on time. A slip moves
the heartbeat arrivals with the mapping, and the watchdog never fires while PC bytes wait unread
in the pty, so a stall neither trips it spuriously nor holds it off.

Ground truth is written with ``groundtruth.GroundTruthWriter`` (``tunnelbot-groundtruth/1``)
at ``ground_truth_rate``; :meth:`Simulation.truth` is the latest sample as a dict.

Isolation. Each simulation has a CAN bus of its own (by default a fresh multicast group on a
fresh UDP port; see ``can_bus``), claimed for this process, and a named channel where
something is already talking is refused. The pty link and the temp ground truth live in a
run directory named after the process (``rundir``), removed on stop and swept by the next
simulation if this one was killed. A ground-truth file is locked while it is written, so a
second simulation given the same path is refused rather than interleaved into it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import can
import numpy as np

from ..firmware_protocol import messages as m
from ..typed_yaml import from_mapping, param, to_mapping
from . import can_bus
from .errors import SimError
from .faults import MOTOR_NAMES, Fault, FaultPlan, FaultSchedule
from .host_board import HostBoard, HostSettings
from .motor import MotorBank, flipper_motor, track_motor
from .pty_port import PtyPort
from .rundir import RunDir
from .slave_board import Channel, SlaveBoard, SlaveParams

__all__ = ["MOTOR_NAMES", "SimConfig", "Simulation"]

log = logging.getLogger(__name__)

_TRACK = (True, True, False, False, False, False)
#: s the loop thread sleeps between physics steps while the serial port has I/O waiting: long
#: enough for the port's thread to take the GIL, short against the 1 ms step
_IO_YIELD = 1e-4


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """Everything the twins are built and wired with (defaults = configs/tunnelbot.yaml)."""

    # geometry and drivetrain
    track_gauge: float = param(default=0.50, unit="m", gt=0.05, le=3.0)
    steering_efficiency: float = param(default=0.80, gt=0.1, le=1.0)
    sprocket_radius: float = param(default=0.085, unit="m", gt=0.005, le=0.5)
    track_gear_ratio: float = param(default=28.0, gt=0.0, le=10000.0)
    flipper_gear_ratio: float = param(default=160.0, gt=0.0, le=100000.0)
    encoder_ticks_per_rev: int = param(default=2048, ge=4, le=1 << 20)
    track_length: float = param(default=0.65, unit="m", gt=0.05, le=5.0)
    flipper_length: float = param(default=0.30, unit="m", gt=0.01, le=2.0)
    flipper_min_angle: float = param(default=-1.5708, unit="rad", ge=-math.pi, le=math.pi)
    flipper_max_angle: float = param(default=1.5708, unit="rad", ge=-math.pi, le=math.pi)
    body_length: float = param(default=0.80, unit="m", gt=0.05, le=5.0)
    body_width: float = param(default=0.60, unit="m", gt=0.05, le=5.0)
    body_height: float = param(default=0.30, unit="m", gt=0.02, le=3.0)
    mass: float = param(default=65.0, unit="kg", gt=0.1, le=5000.0)
    # wiring (six motors in spec order)
    motor_slave: tuple[int, int, int, int, int, int] = param(default=(1, 1, 2, 2, 3, 3), ge=1, le=15)
    motor_channel: tuple[int, int, int, int, int, int] = param(default=(0, 1, 0, 1, 0, 1), ge=0, le=1)
    motor_inverted: tuple[bool, bool, bool, bool, bool, bool] = (False, True, False, True, False, True)
    max_current: tuple[float, float, float, float, float, float] = param(
        default=(20.0, 20.0, 8.0, 8.0, 8.0, 8.0), unit="A", gt=0.0, le=100.0
    )
    slave_ids: tuple[int, ...] = param(default=(1, 2, 3), ge=1, le=15, min_len=1, max_len=15)
    supply_voltage: float = param(default=24.0, unit="V", gt=1.0, le=100.0)
    # serial line
    baudrate: int = param(default=1_000_000, unit="bit/s", ge=1200, le=12_000_000)
    serial_latency: float = param(default=0.0, unit="s", ge=0.0, le=1.0, doc="USB-serial adapter latency")
    # host firmware parameters (the values a reset returns to)
    telemetry_rate: float = param(default=100.0, unit="Hz", ge=1.0, le=1000.0)
    watchdog_timeout: float = param(default=0.10, unit="s", ge=0.005, le=10.0)
    range_stop_distance: float = param(default=0.35, unit="m", ge=0.0, le=10.0)
    max_track_speed: float = param(default=1.0, unit="m/s", ge=0.01, le=5.0)
    max_flipper_speed: float = param(default=1.0, unit="rad/s", ge=0.01, le=20.0)
    slave_report_rate: float = param(default=100.0, unit="Hz", ge=1.0, le=1000.0)
    track_kp: float = param(default=20.0, unit="V/(m/s)", ge=0.0, le=1e4)
    track_ki: float = param(default=150.0, unit="V/m", ge=0.0, le=1e5)
    track_kd: float = param(default=0.0, unit="V/(m/s^2)", ge=0.0, le=1e3)
    flipper_kp: float = param(default=400.0, unit="V/rad", ge=0.0, le=1e5)
    flipper_ki: float = param(default=200.0, unit="V/(rad s)", ge=0.0, le=1e5)
    flipper_kd: float = param(default=5.0, unit="V/(rad/s)", ge=0.0, le=1e3)
    firmware_version: str = param(default="1.0.0-sim", min_len=1, max_len=16)
    slave_host_timeout: float = param(default=0.1, unit="s", gt=0.0, le=10.0, doc="slaves hold without targets")
    slave_status_rate: float = param(default=10.0, unit="Hz", ge=0.1, le=1000.0)
    # sensors
    tilt_noise_std: float = param(default=0.002, unit="rad", ge=0.0, le=0.5)
    range_xyz: tuple[float, float, float] = param(default=(0.40, 0.0, 0.20), unit="m", ge=-5.0, le=5.0)
    range_rpy: tuple[float, float, float] = param(default=(0.0, 0.0, 0.0), unit="rad", ge=-7.0, le=7.0)
    range_min: float = param(default=0.05, unit="m", ge=0.0, le=10.0)
    range_max: float = param(default=8.0, unit="m", gt=0.0, le=100.0)
    range_noise_std: float = param(default=0.01, unit="m", ge=0.0, le=1.0)
    kinect_xyz: tuple[float, float, float] = param(default=(0.30, 0.0, 0.45), unit="m", ge=-5.0, le=5.0)
    # the same mount as configs/tunnelbot.yaml's sensors.kinect (pitched up 12°), which `tunnelbot sim` passes
    kinect_rpy: tuple[float, float, float] = param(default=(-1.3614, 0.0, -1.5708), unit="rad", ge=-7.0, le=7.0)
    # simulation
    physics_rate: float = param(default=1000.0, unit="Hz", ge=100.0, le=10000.0)
    steps_per_tick: int = param(default=10, ge=1, le=100, doc="physics steps per I/O tick")
    realtime_max_lag: float = param(
        default=0.02, unit="s", ge=0.0, le=1.0, doc="real time: catch up at most this much, then let sim time slip"
    )
    contact_period: float = param(default=0.02, unit="s", gt=0.0, le=0.1, doc="vehicle floor-contact solve period")
    ground_truth_rate: float = param(default=100.0, unit="Hz", gt=0.0, le=10000.0)
    start_s: float = param(default=1.0, unit="m", ge=0.0, doc="start position along the tunnel centreline")
    can_channel: str | None = param(default=None, doc="INTERFACE:CHANNEL; a SocketCAN channel is used if it exists")
    can_listen: float = param(
        default=0.25, unit="s", ge=0.0, le=10.0, doc="listen on a named CAN channel before starting: refuse if busy"
    )

    def validate(self, fail) -> None:
        if self.flipper_min_angle >= self.flipper_max_angle:
            fail("flipper_min_angle", f"below flipper_max_angle ({self.flipper_max_angle:g})",
                 f"{self.flipper_min_angle:g}")  # fmt: skip
        pairs = list(zip(self.motor_slave, self.motor_channel, strict=True))
        for i, (sid, ch) in enumerate(pairs):
            if sid not in self.slave_ids:
                fail(f"motor_slave[{i}]", f"one of slave_ids {list(self.slave_ids)}", str(sid))
            if (sid, ch) in pairs[:i]:
                fail(f"motor_channel[{i}]", "a slave channel not used by another motor", f"slave {sid} channel {ch}")
        if self.range_min >= self.range_max:
            fail("range_min", f"below range_max ({self.range_max:g} m)", f"{self.range_min:g} m")
        if self.watchdog_timeout * self.physics_rate < 2:
            fail("watchdog_timeout", "at least two physics steps", f"{self.watchdog_timeout:g} s")

    def checked(self) -> SimConfig:
        """This configuration validated like a YAML file (SchemaError naming the key)."""
        return from_mapping(SimConfig, to_mapping(self), source="simulation config")

    @property
    def metres_per_tick(self) -> float:
        return 2 * math.pi * self.sprocket_radius / (self.encoder_ticks_per_rev * self.track_gear_ratio)

    def host_params(self) -> dict[int, float]:
        P = m.ParamId
        return {
            int(P.TRACK_KP): self.track_kp,
            int(P.TRACK_KI): self.track_ki,
            int(P.TRACK_KD): self.track_kd,
            int(P.FLIPPER_KP): self.flipper_kp,
            int(P.FLIPPER_KI): self.flipper_ki,
            int(P.FLIPPER_KD): self.flipper_kd,
            int(P.WATCHDOG_TIMEOUT): self.watchdog_timeout,
            int(P.TELEMETRY_RATE): self.telemetry_rate,
            int(P.RANGE_STOP_DISTANCE): self.range_stop_distance,
            int(P.MAX_TRACK_SPEED): self.max_track_speed,
            int(P.SLAVE_REPORT_RATE): self.slave_report_rate,
            int(P.MAX_FLIPPER_SPEED): self.max_flipper_speed,
        }


def _rpy_xyz(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    out = np.eye(4)
    out[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    out[:3, 3] = xyz
    return out


class Simulation:
    """The twins of the whole robot, reached through a real pty and a real CAN bus."""

    def __init__(
        self,
        config: SimConfig | None = None,
        *,
        world: Any = None,
        faults: FaultPlan | Iterable[Fault] | None = None,
        seed: int = 0,
        realtime: bool = True,
        speed: float | None = None,
        kinect: bool = False,
        ground_truth_path: str | Path | None = None,
        can_channel: str | None = None,
    ) -> None:
        from .vehicle import TrackedVehicle, VehicleParams  # the WORLD engineer's modules
        from .world import TunnelWorld
        from .world_config import WorldConfig, default_world_config

        self.config = cfg = (config or SimConfig()).checked()
        self.seed = int(seed)
        self.realtime = realtime
        if speed is not None and not speed > 0:
            raise SimError(f"simulation speed: expected a positive factor of real time, found {speed!r}")
        self.speed = 1.0 if realtime else speed  # None: as fast as possible
        self.dt = 1.0 / cfg.physics_rate
        self.tick_steps = cfg.steps_per_tick
        # One simulation per bus, refused before the (slow) world is built: claimed here against another
        # simulation on this machine, heard out in open() against anyone talking on a channel asked for.
        self._requested_channel = can_channel or cfg.can_channel
        self.can_channel = can_bus.resolve(self._requested_channel, strict=bool(can_channel))
        self._can_claim: Any = can_bus.claim(self.can_channel)
        if isinstance(world, TunnelWorld):
            self.world = world
        else:
            wcfg = world if isinstance(world, WorldConfig) else default_world_config(seed=self.seed)
            self.world = TunnelWorld(wcfg)
        vparams = VehicleParams.from_config(
            cfg,
            tilt_noise_std=cfg.tilt_noise_std,
            range_xyz=cfg.range_xyz,
            range_rpy=cfg.range_rpy,
            range_min=cfg.range_min,
            range_max=cfg.range_max,
            range_noise_std=cfg.range_noise_std,
            contact_period=cfg.contact_period,
        )
        self.vehicle = TrackedVehicle(vparams, self.world, seed=self.seed, start_s=min(cfg.start_s, self.world.length))
        self.schedule = FaultSchedule(faults, seed=self.seed)
        self._sensor_rng = np.random.default_rng([self.seed, 0x5E45])
        self.kinect_enabled = kinect
        self.kinect_address: str | None = None
        self._kinect_server: Any = None
        self._gt_path = Path(ground_truth_path) if ground_truth_path is not None else None
        self._gt_is_temp = False  # a file of our own making is removed on stop; a given path is kept
        self._gt_writer: Any = None
        self._buses: list[Any] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._truth: dict = {}
        self._error: BaseException | None = None
        self.time = 0.0
        self.ticks = 0
        self.overruns = 0  # real time: times the clock slipped behind the wall clock (machine stalled)
        self.slipped = 0.0  # s of simulation time given up to those slips
        self.max_lag = 0.0  # s, the largest lag caught up without slipping
        self._serving = False  # the host answers the serial line from the pty's thread
        self._replug_at: float | None = None
        self._slave_bus: Any = None
        self._clock_ref: tuple[float, float, float] | None = None  # wall0, sim0, speed
        self._gt_period = 1.0 / cfg.ground_truth_rate
        self._gt_next = 0.0
        self._build_drivetrain()
        # the pty link and the temp ground truth live in a directory named after this process, which the
        # next simulation sweeps away if this one dies without removing it (see rundir)
        self._run_dir = RunDir()
        self.port = PtyPort(
            baudrate=cfg.baudrate,
            latency=cfg.serial_latency,
            link_dir=self._run_dir.path,
            tx_hook=self._tx_hook,
            rx_hook=self._rx_hook,
        )
        self.host: HostBoard | None = None
        self.slaves: list[SlaveBoard] = []
        self._started = False

    # -- construction ------------------------------------------------------------------
    def _build_drivetrain(self) -> None:
        cfg = self.config
        tpr = cfg.encoder_ticks_per_rev
        # Half the body's mass, reflected through the sprocket, is part of each track motor's inertia:
        # the vehicle's load torque includes m·a (from its lagged acceleration estimate), which fed
        # back explicitly to a motor ~6x lighter than the body is unstable; tick() takes it back out.
        body = 0.5 * cfg.mass * cfg.sprocket_radius**2
        params = [
            track_motor(
                gear_ratio=cfg.track_gear_ratio, ticks_per_rev=tpr, max_current=cfg.max_current[i], load_inertia=body
            )
            if _TRACK[i]
            else flipper_motor(gear_ratio=cfg.flipper_gear_ratio, ticks_per_rev=tpr, max_current=cfg.max_current[i])
            for i in range(6)
        ]
        self.bank = MotorBank(params)
        self.sign = np.array([-1.0 if inv else 1.0 for inv in cfg.motor_inverted])
        self._voltage = np.zeros(6)

    def _make_slaves(self) -> list[SlaveBoard]:
        cfg = self.config
        sp = SlaveParams(
            track_kp=cfg.track_kp,
            track_ki=cfg.track_ki,
            track_kd=cfg.track_kd,
            flipper_kp=cfg.flipper_kp,
            flipper_ki=cfg.flipper_ki,
            flipper_kd=cfg.flipper_kd,
            slave_report_rate=cfg.slave_report_rate,
            max_flipper_speed=cfg.max_flipper_speed,
            max_track_speed=cfg.max_track_speed,
        )
        slaves = []
        for sid in cfg.slave_ids:
            chans = []
            for ch in (0, 1):
                idx = next((i for i in range(6) if cfg.motor_slave[i] == sid and cfg.motor_channel[i] == ch), None)
                if idx is None:
                    continue
                if _TRACK[idx]:
                    unit = cfg.sprocket_radius / cfg.track_gear_ratio
                    lo, hi = -math.inf, math.inf
                else:
                    unit = 1.0 / cfg.flipper_gear_ratio
                    # the arm's limits in the motor's own direction
                    a, b = cfg.flipper_min_angle, cfg.flipper_max_angle
                    lo, hi = (a, b) if not cfg.motor_inverted[idx] else (-b, -a)
                chans.append(
                    Channel(
                        motor=idx,
                        kind="track" if _TRACK[idx] else "flipper",
                        unit_per_rad=unit,
                        ticks_per_unit=cfg.encoder_ticks_per_rev / (2 * math.pi) / unit,
                        min_pos=lo,
                        max_pos=hi,
                    )
                )
            if len(chans) != 2:
                raise SimError(f"simulation config: slave {sid} drives {len(chans)} motor(s); each slave drives two")
            slaves.append(
                SlaveBoard(
                    sid,
                    (chans[0], chans[1]),
                    self.bank,
                    self._slave_bus,
                    params=replace(sp),
                    supply_voltage=cfg.supply_voltage,
                    host_timeout=cfg.slave_host_timeout,
                    status_rate=cfg.slave_status_rate,
                    faults=self.schedule,
                )
            )
        return slaves

    def _open_bus(self) -> Any:
        bus = can_bus.open_bus(self.can_channel)
        self._buses.append(bus)
        return bus

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> Simulation:
        """:meth:`open` and :meth:`run`: the twins are up and the clock runs."""
        self.open()
        return self.run()

    def open(self) -> Simulation:
        """Create the pty and the CAN sockets and build the boards, without starting the clock.

        A test can open the tty in between and see the boot HELLO; :meth:`tick` can also be
        called by hand to step the simulation deterministically.
        """
        if self._started:
            return self
        cfg = self.config
        try:
            # a fresh channel's port was free a moment ago: nobody can be talking on it
            if self.can_channel == self._requested_channel:
                can_bus.ensure_quiet(self.can_channel, self.config.can_listen)
            self.port.open()
            host_bus = self._open_bus()
            # The three slave twins share one socket (each filters its own id): a multicast
            # bus delivers every frame to every socket, so fewer sockets is less work.
            self._slave_bus = self._open_bus()
            self.slaves = self._make_slaves()
            settings = HostSettings(
                params=cfg.host_params(),
                motor_slave=cfg.motor_slave,
                motor_channel=cfg.motor_channel,
                motor_inverted=cfg.motor_inverted,
                motor_kind=tuple("track" if k else "flipper" for k in _TRACK),
                slave_ids=cfg.slave_ids,
                flipper_min_angle=cfg.flipper_min_angle,
                flipper_max_angle=cfg.flipper_max_angle,
                firmware_version=cfg.firmware_version,
            )
            self.host = HostBoard(
                settings,
                self.port,
                host_bus,
                read_tilt=self._read_tilt,
                read_range=self._read_range,
                clock=self.wall_to_sim,
            )
            self._open_ground_truth()
            if self.kinect_enabled:
                self._start_kinect()
        except BaseException:
            self._close_resources()
            raise
        self._started = True
        self.vehicle.range_true()  # the first ray cast builds the scene's BVH (~0.3 s): not inside a tick
        self._snapshot()
        return self

    def run(self) -> Simulation:
        """Start the simulation thread (real time, or faster)."""
        if not self._started:
            self.open()
        if self._thread is not None:
            return self
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="sim-loop", daemon=True)
        self._thread.start()
        log.info("simulation: serial %s, CAN %s", self.serial_port, self.can_channel)
        return self

    def stop(self) -> None:
        """Stop the thread and close every port (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_resources()
        self._started = False

    close = stop

    def _close_resources(self) -> None:
        if self._kinect_server is not None:
            try:
                self._kinect_server.stop()
            except Exception as err:
                log.warning("simulation: kinect server stop: %s", err)
            self._kinect_server = None
        self.port.close()
        for bus in self._buses:
            try:
                bus.shutdown()
            except Exception as err:
                log.warning("simulation: CAN shutdown: %s", err)
        self._buses.clear()
        if self._can_claim is not None:
            self._can_claim.close()
            self._can_claim = None
        if self._gt_writer is not None:
            self._gt_writer.close()
            self._gt_writer = None
        if self._gt_is_temp and self._gt_path is not None:
            self._gt_path.unlink(missing_ok=True)
        self._run_dir.close()

    def __enter__(self) -> Simulation:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- public face -------------------------------------------------------------------
    @property
    def serial_port(self) -> str:
        """The tty path for the driver (a stable link to the current /dev/pts/N)."""
        return self.port.path

    @property
    def serial_device(self) -> str | None:
        """The pty behind :attr:`serial_port` right now (None while the cable is pulled)."""
        return self.port.device

    @property
    def can_bus_kwargs(self) -> dict[str, object]:
        """``can.Bus(**sim.can_bus_kwargs)`` joins this simulation's bus from any process (python-can)."""
        return can_bus.bus_kwargs(self.can_channel)

    @property
    def ground_truth_path(self) -> Path | None:
        """Where the ground truth is written: the path given, else a temp file removed on stop."""
        return self._gt_path

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the simulation thread, if any."""
        return self._error

    def truth(self) -> dict:
        """The latest true state: pose, speeds, slip, encoder truth (a copy; safe from any thread)."""
        with self._lock:
            return dict(self._truth)

    def inject(self, fault: Fault) -> None:
        """Start ``fault`` now (its ``start`` counts from the current simulation time)."""
        with self._lock:
            self.schedule.add(fault.shifted(self.time))

    def wait_until(self, sim_time: float, timeout: float | None = None) -> bool:
        """Block until the simulation clock reaches ``sim_time`` (False on timeout or if it stopped)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.time < sim_time:
            if not self.running or (deadline is not None and time.monotonic() > deadline):
                return False
            time.sleep(0.002)
        return True

    # -- sensors and faults (called from the boards) -------------------------------------
    def _read_tilt(self, t: float) -> tuple[float, float] | None:
        if self.schedule.dropout("tilt", t):
            return None
        return self.vehicle.tilt_reading(self._sensor_rng)

    def _read_range(self, t: float) -> float | None:
        if self.schedule.dropout("range", t):
            return None
        return self.vehicle.range_reading(self._sensor_rng)

    def _tx_hook(self, data: bytes) -> tuple[bytes, float]:
        t = self.time
        return self.schedule.mangle(data, t, "to_pc"), self.schedule.extra_latency(t)

    def _rx_hook(self, data: bytes) -> bytes:
        return self.schedule.mangle(data, self.time, "to_board")

    def _fire_events(self, t: float) -> None:
        if self._replug_at is not None and t >= self._replug_at:
            self._replug_at = None
            self.port.replug()
        for f in self.schedule.due_events(t):
            log.info("simulation: fault %s at %.3f s", f.kind, t)
            if f.kind == "pty_hangup":
                self.port.hangup(None)
                self._replug_at = None if f.duration is None else t + f.duration
            elif f.kind == "board_reset" and self.host is not None:
                self.host.reset(t, downtime=f.duration if f.duration is not None else 0.2)
            elif f.kind == "slave_bus_off":
                for s in self.slaves:
                    if s.slave_id == f.slave:
                        s.bus_off(t, f.duration)

    # -- ground truth and kinect -----------------------------------------------------------
    def _open_ground_truth(self) -> None:
        from .groundtruth import GroundTruthWriter

        if self._gt_path is None:
            self._gt_path = self._run_dir.path / "ground_truth.gt.csv"
            self._gt_is_temp = True
        meta = {
            "seed": self.seed,
            "sim_config": to_mapping(self.config),
            "vehicle": to_mapping(self.vehicle.params),
            "motors": list(MOTOR_NAMES),
        }
        self._gt_writer = GroundTruthWriter(self._gt_path, world_truth=self.world.truth(), meta=meta)

    def _start_kinect(self) -> None:
        try:
            from .kinect_sim import KinectSim
        except ImportError as err:
            raise SimError(
                f"simulation: kinect=True needs hil_mocks.kinect_sim, which is not available ({err})"
            ) from None
        from .kinect_server import KinectServer

        cfg = self.config
        T_base_kinect = _rpy_xyz(cfg.kinect_xyz, cfg.kinect_rpy)
        renderer = KinectSim(self.world, T_base_kinect=T_base_kinect, seed=self.seed)
        self._kinect_server = KinectServer(renderer, self._kinect_pose, pacing="sim")
        self._kinect_server.start()
        self.kinect_address = self._kinect_server.address

    def _kinect_pose(self) -> tuple[np.ndarray, float]:
        return self.vehicle.T_world_base, self.time

    # -- the loop ----------------------------------------------------------------------
    def wall_to_sim(self, mono: float) -> float:
        """Simulation time of a ``time.monotonic()`` instant (paced runs; else the current time).

        The pty stamps each chunk it receives, so the host knows when a heartbeat really
        arrived. The mapping is the one that paces the ticks; while the clock lags the wall
        clock (by at most the catch-up limit) an arrival can lie slightly ahead of
        :attr:`time`: the board will have got it by the time its clock gets there.
        """
        ref = self._clock_ref
        if ref is None:
            return self.time
        wall0, sim0, speed = ref
        return max(0.0, sim0 + (mono - wall0) * speed)

    def _run(self) -> None:
        period = self.tick_steps * self.dt
        host = self.host
        if host is not None:
            host.serve_serial(lambda: self.time)
            self._serving = True
        try:
            if self.speed is None:
                while not self._stop.is_set():
                    self.tick()
                    time.sleep(0)  # let the pty thread and the PC in
                return
            speed = self.speed
            max_lag = max(self.config.realtime_max_lag, period)  # sim seconds of catch-up allowed
            wall0, sim0 = time.monotonic(), self.time
            self._clock_ref = (wall0, sim0, speed)
            while not self._stop.is_set():
                self.tick()
                lag = time.monotonic() - (wall0 + (self.time - sim0) / speed)  # wall s behind schedule
                if lag < 0:
                    self._stop.wait(-lag)
                elif lag * speed > max_lag:
                    # the machine stalled: let the simulation slip rather than replay the gap in a burst
                    self.overruns += 1
                    self.slipped += lag * speed
                    wall0 += lag
                    if host is not None:
                        with host.lock:  # heartbeat arrivals move with the mapping they were stamped in
                            self._clock_ref = (wall0, sim0, speed)
                            host.clock_slipped(lag * speed)
                    else:
                        self._clock_ref = (wall0, sim0, speed)
                else:
                    self.max_lag = max(self.max_lag, lag * speed)
        except BaseException as err:  # record it for the owner, then stop
            self._error = err
            log.exception("simulation thread stopped")
        finally:
            self._serving = False
            if host is not None:
                host.stop_serving()
            self._clock_ref = None

    def tick(self) -> None:
        """One I/O tick and ``steps_per_tick`` physics steps (the loop thread calls this).

        Called by hand (the clock not running), it also handles the serial bytes that arrived
        since the last tick, so stepped tests are deterministic for what they sent in between.
        """
        host = self.host
        slaves = self.slaves
        bank = self.bank
        vehicle = self.vehicle
        sign = self.sign
        dt = self.dt
        volt = self._voltage
        t = self.time
        if host is not None:
            with host.lock:
                self._fire_events(t)
                host.poll(t)
        else:
            self._fire_events(t)
        self._poll_slaves(t)
        load = np.zeros(6)
        rolling = np.zeros(6)  # the tracks' rolling resistance, at the sprockets: friction, not load
        breakaway = np.zeros(6)
        vp = vehicle.params
        inertial = 0.5 * vp.mass * vp.sprocket_radius
        a_max = vp.traction * 9.81  # the ground cannot accelerate the body harder than traction allows
        serving = self._serving
        port = self.port
        for i in range(self.tick_steps):
            if serving and i and port.io_pending():
                time.sleep(_IO_YIELD)  # let the UART interrupt (the pty's thread) in between physics steps
            for s in slaves:
                s.control(t, dt, volt)
            lt = vehicle.load_torque()
            ft = vehicle.flipper_load_torque()
            a = inertial * max(-a_max, min(a_max, vehicle.accel))  # the body's inertia is in the motors' J
            load[0] = lt[0] - a
            load[1] = lt[1] - a
            load[2:] = ft
            rolling[:2], breakaway[:2] = vehicle.rolling_friction()
            bank.step(dt, volt, load * sign, rolling, breakaway)
            out = bank.output_speed * sign
            ang = bank.output_angle * sign
            vehicle.step(dt, float(out[0]), float(out[1]), (float(ang[2]), float(ang[3]), float(ang[4]), float(ang[5])))
            t = round(t + dt, 9)
            self.time = t
            for s in slaves:
                s.report(t)
            if host is not None:
                host.step(t)
            if t + 1e-9 >= self._gt_next:
                self._gt_next += self._gt_period
                sample = vehicle.truth_sample(time.monotonic_ns())
                if self._gt_writer is not None:
                    self._gt_writer.write(sample)
                self._snapshot(sample)
        self.ticks += 1
        if self._kinect_server is not None:
            self._kinect_server.tick(t)

    def _poll_slaves(self, t: float) -> None:
        bus = self._slave_bus
        if bus is None:
            return
        slaves = self.slaves
        while True:
            try:
                msg = bus.recv(0)
            except (can.CanError, OSError) as err:
                log.debug("simulation: slave bus receive: %s", err)
                return
            if msg is None:
                return
            for s in slaves:
                s.handle(t, msg)

    def _snapshot(self, sample_obj: Any = None) -> None:
        v = self.vehicle
        if sample_obj is None:
            sample_obj = v.truth_sample(time.monotonic_ns())
        sample = sample_obj.to_dict()
        bank = self.bank
        enc_true = (bank.angle * bank.ticks_per_rad).tolist()
        sample.update(
            time=self.time,
            encoder_true=enc_true,
            encoder_counts=bank.encoder_counts.tolist(),
            motor_current=bank.current.tolist(),
            motor_voltage=bank.voltage.tolist(),
            track_speed=(bank.output_speed[:2] * self.sign[:2] * self.config.sprocket_radius).tolist(),
        )
        with self._lock:
            self._truth = sample
