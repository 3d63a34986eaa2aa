"""``tunnelbot sim``: run the robot's twins as a process, reachable like the real robot.

Prints where to connect, one ``key=value`` line each (then ``ready``), flushed at once so a
script or test can read them::

    serial=/tmp/tunnelbot-sim-4242-1234567-abc123/ttyTB0   # open like /dev/ttyUSB0 (baud rate from the config)
    serial_device=/dev/pts/7                                # the pty behind it right now
    baudrate=1000000
    can=udp_multicast:239.17.4.201:24817                    # INTERFACE:CHANNEL for tunnelbot (group:port)
    can_bus={"interface": "udp_multicast", "channel": "239.17.4.201", "port": 24817, "fd": false}
    kinect=sim://127.0.0.1:40123                            # only with --kinect
    ground_truth=/tmp/tunnelbot-sim-4242-1234567-abc123/ground_truth.gt.csv
    ready

``can_bus`` is JSON for python-can: ``can.Bus(**json.loads(value))`` joins the bus from any
program. Each simulation has a bus of its own (a fresh group and port); ``--can`` names one,
and a channel where another simulation (or a real board) is already talking is refused.

Runs until Ctrl-C / SIGINT / SIGTERM / SIGHUP, then stops cleanly (exit 0). The ground truth
goes to a temp file that is removed on exit, unless ``--ground-truth`` names a file to keep.
Everything temporary is in one directory named after the process, which the next simulation
sweeps away if this one was killed (SIGKILL) before it could. A bad config, world or fault
file fails before anything starts, with one line naming the file and the key.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import TYPE_CHECKING

from ..hil_mocks.errors import SimError
from ..typed_yaml import SchemaError
from .arguments import integer, number

if TYPE_CHECKING:
    from .config import Config


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``sim`` command."""
    p = sub.add_parser(
        "sim",
        help="run the board twins (host on a pty, slaves on CAN) on simulated tracks in a simulated tunnel",
        description="Start the twins and print the serial device and CAN channel to use; runs until Ctrl-C.",
    )
    p.add_argument("--config", metavar="FILE", help="robot configuration (default: the shipped one)")
    p.add_argument("--world", metavar="FILE", help="tunnel world YAML (default: the built-in roadway)")
    p.add_argument("--faults", metavar="FILE", help="fault plan YAML (see hil_mocks/faults.py)")
    p.add_argument(
        "--seed", type=integer(0, 2**32 - 1), default=0, metavar="N", help="seed of the world, noise and fault dice"
    )
    p.add_argument("--faster", action="store_true", help="run faster than real time (as fast as the CPU allows)")
    p.add_argument(
        "--speed",
        type=number(0, 1e4, lo_open=True, unit="x real time"),
        metavar="X",
        help="with --faster: X times real time instead of flat out",
    )
    p.add_argument("--kinect", action="store_true", help="also serve a simulated Kinect v2 (sim:// address)")
    p.add_argument("--ground-truth", metavar="FILE",
                   help="write the ground truth here and keep it (default: a temp file, removed on exit)")  # fmt: skip
    p.add_argument("--can", metavar="CHANNEL", help="CAN channel to use (default: the config's if it exists, "
                   "else a fresh udp_multicast group)")  # fmt: skip
    p.set_defaults(func=_run)


def sim_config_from(cfg: Config):
    """The twins' build for a robot configuration (lives here: hil_mocks may not import robot)."""
    from ..hil_mocks.sim_config import SimConfig
    from .config import MOTOR_NAMES

    g = cfg.geometry
    motors = cfg.motors
    names = [mo.name for mo in motors]
    mo = [motors[names.index(n)] for n in MOTOR_NAMES]  # the twins' motor order
    rng = cfg.sensors.range
    lim = cfg.limits
    try:
        return SimConfig(
            track_gauge=g.track_gauge,
            steering_efficiency=g.steering_efficiency,
            sprocket_radius=g.sprocket_radius,
            track_gear_ratio=g.track_gear_ratio,
            flipper_gear_ratio=g.flipper_gear_ratio,
            encoder_ticks_per_rev=g.encoder_ticks_per_rev,
            track_length=g.track_length,
            flipper_length=g.flipper_length,
            flipper_min_angle=g.flipper_min_angle,
            flipper_max_angle=g.flipper_max_angle,
            body_length=g.body_length,
            body_width=g.body_width,
            body_height=g.body_height,
            mass=g.mass,
            motor_slave=tuple(x.slave for x in mo),
            motor_channel=tuple(x.channel for x in mo),
            motor_inverted=tuple(x.inverted for x in mo),
            max_current=tuple(x.max_current for x in mo),
            slave_ids=tuple(s.id for s in cfg.slaves),
            baudrate=cfg.devices.baudrate,
            telemetry_rate=cfg.telemetry.rate,
            watchdog_timeout=lim.watchdog_timeout,
            range_stop_distance=lim.min_stop_distance,
            max_track_speed=lim.max_track_speed,
            max_flipper_speed=lim.max_flipper_speed,
            tilt_noise_std=cfg.sensors.tilt.noise_std,
            range_xyz=rng.mount.xyz,
            range_rpy=rng.mount.rpy,
            range_min=rng.min_range,
            range_max=rng.max_range,
            range_noise_std=rng.noise_std,
            kinect_xyz=cfg.sensors.kinect.xyz,
            kinect_rpy=cfg.sensors.kinect.rpy,
            can_channel=cfg.devices.can_channel if cfg.devices.can_channel.startswith("socketcan:") else None,
        ).checked()
    except SchemaError as err:  # a robot the twins cannot be built for: say which number
        raise SimError(f"robot config cannot be simulated: {err}") from None


def _run(args: argparse.Namespace) -> int:
    from ..hil_mocks.faults import load_faults
    from ..hil_mocks.simulation import Simulation
    from ..hil_mocks.world_config import load_world
    from .config import load_config

    # everything that can be wrong with the input fails here, before a port is opened
    cfg = load_config(args.config)
    sim_cfg = sim_config_from(cfg)
    world = load_world(args.world) if args.world else None
    faults = load_faults(args.faults) if args.faults else None
    if args.speed is not None and (not args.faster or args.speed <= 0):
        raise SimError(f"--speed {args.speed:g}: expected a positive factor, together with --faster")

    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    # SIGHUP too: a closed terminal must not leave the temp files to the next simulation's sweep
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    sim = None
    try:
        sim = Simulation(
            sim_cfg,
            world=world,
            faults=faults,
            seed=args.seed,
            realtime=not args.faster,
            speed=args.speed,
            kinect=args.kinect,
            ground_truth_path=args.ground_truth,  # None: the simulation's own temp file, removed when it stops
            can_channel=args.can,
        )
        sim.start()
        out = sys.stdout
        out.write(f"serial={sim.serial_port}\n")
        out.write(f"serial_device={sim.serial_device}\n")
        out.write(f"baudrate={sim_cfg.baudrate}\n")
        out.write(f"can={sim.can_channel}\n")
        out.write(f"can_bus={json.dumps(sim.can_bus_kwargs)}\n")
        if sim.kinect_address:
            out.write(f"kinect={sim.kinect_address}\n")
        out.write(f"ground_truth={sim.ground_truth_path}\n")
        out.write("ready\n")
        out.flush()
        while not stop.wait(0.2):
            if not sim.running:
                err = sim.error
                raise SimError(f"simulation stopped: {type(err).__name__}: {err}" if err else "simulation stopped")
    finally:
        if sim is not None:
            sim.stop()
        for s, h in previous.items():
            signal.signal(s, h)
    if not args.quiet:
        print(f"tunnelbot sim: stopped after {sim.time:.1f} s of simulated time", file=sys.stderr)
    return 0
