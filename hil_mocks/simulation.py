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
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import can
import numpy as np

from ..typed_yaml import to_mapping
from . import can_bus
from .errors import SimError
from .faults import MOTOR_NAMES, Fault, FaultPlan, FaultSchedule
from .host_board import HostBoard
from .pty_port import PtyPort
from .rundir import RunDir
from .sim_config import SimConfig, transform_from_xyz_rpy
from .sim_wiring import drivetrain, host_settings, slave_boards
from .slave_board import SlaveBoard

__all__ = ["MOTOR_NAMES", "Simulation"]

log = logging.getLogger(__name__)

#: s the loop thread sleeps between physics steps while the serial port has I/O waiting: long
#: enough for the port's thread to take the GIL, short against the 1 ms step
_IO_YIELD = 1e-4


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
        self.bank, self.sign = drivetrain(cfg)
        self._voltage = np.zeros(6)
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
            self.slaves = slave_boards(cfg, self.bank, self._slave_bus, self.schedule)
            self.host = HostBoard(
                host_settings(cfg),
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
        T_base_kinect = transform_from_xyz_rpy(cfg.kinect_xyz, cfg.kinect_rpy)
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
