"""The demo's world and its twins: the generated roadway, the boards and the simulated Kinect
in two child processes, and the route along the world's centreline.

:func:`demo_world` lays out a roadway as plain data; :class:`Twins` starts the boards (host
board on a pty, three slaves on a CAN bus, motors, vehicle physics, ground truth) and the
simulated Kinect (ray-cast renderer behind a ``sim://`` socket) that looks through the
vehicle's true pose, shared between the two processes in memory. Separate processes keep
the 1 kHz physics real-time while a frame renders (one process would share one interpreter
lock between them). :class:`GroundTruthTail` follows the twins' ground-truth file as it grows.
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..typed_yaml import from_mapping
from .errors import DemoError

__all__ = ["FLIPPERS_RAISED", "GroundTruthTail", "Twins", "demo_world"]

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------- the world


def demo_world(length: float = 24.0, seed: int = 1) -> dict:
    """A roadway of ``length`` m as plain data (``WorldConfig`` keys): props, debris, featureless span, obstacle.

    Layout by fractions of the length so any ``length`` >= 8 m has every feature: a gentle
    left curve, debris piles at 28 % (left) and 72 % (right), the featureless span from
    42 % to 60 %, and a timber chock on the centreline at 90 %.
    """
    if not 8.0 <= length <= 500.0:
        raise DemoError(f"--length: expected a roadway of 8 to 500 m, found {length:g} m")
    L = float(length)
    rng = np.random.default_rng(seed)
    return {
        "seed": int(seed),
        "length": L,
        "curvature": round(float(rng.uniform(0.015, 0.03)), 4),
        "curve_start": round(0.15 * L, 2),
        "curve_length": round(0.2 * L, 2),
        "slope": 0.02,
        "cross_slope": 0.01,
        "section": "arch",
        "width": 4.0,
        "height": 3.0,
        "wall_roughness": 0.05,
        "support_kind": "props",
        "support_spacing": 1.5,
        "support_start": 1.5,
        "featureless_start": round(0.42 * L, 2),
        "featureless_length": round(0.18 * L, 2),
        "station_spacing": 0.25,  # truth sections close to wherever the measured ones fall
        "debris": [
            {"s": round(0.28 * L, 2), "offset": 0.95, "length": 1.4, "width": 1.0, "height": 0.35, "roughness": 0.25},
            {"s": round(0.72 * L, 2), "offset": -0.95, "length": 1.2, "width": 0.9, "height": 0.30, "roughness": 0.2},
        ],
        "obstacles": [
            {"s": round(0.90 * L, 2), "offset": 0.0, "kind": "box", "length": 0.5, "width": 0.8, "height": 0.4}
        ],
    }


# ---------------------------------------------------------------------------------- the twins

#: Flipper arms raised 20 degrees while driving the roadway: level (0 rad) arms drag over floor bumps and debris,
#: and an arm held against the floor stalls its motor, which the slave board reports as an encoder fault.
FLIPPERS_RAISED = (0.35, 0.35, 0.35, 0.35)

_POSE_SLOTS = 19  # 16 (T_world_base row-major) + sim time + host ns + valid flag


def _world(world_map: dict):
    from ..hil_mocks.world import TunnelWorld
    from ..hil_mocks.world_config import WorldConfig

    return TunnelWorld(from_mapping(WorldConfig, world_map, source="demo world"))


def _parent_gone(ppid: int) -> bool:
    return os.getppid() != ppid


def _physics_main(world_map, seed, gt_path, pose, conn, stop, ppid) -> None:
    """Child process: the boards, CAN bus, motors and vehicle; publishes the true pose for the Kinect."""
    from ..hil_mocks.sim_config import SimConfig
    from ..hil_mocks.simulation import Simulation

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s twins: %(message)s")
    sim = None
    try:
        world = _world(world_map)
        sim = Simulation(SimConfig(), world=world, seed=seed, realtime=True, ground_truth_path=gt_path)
        sim.start()

        def publish() -> None:
            tr = sim.truth()
            if "x" not in tr:
                return
            from ..hil_mocks.groundtruth import matrix_from_quat

            T = np.eye(4)
            T[:3, :3] = matrix_from_quat(tr["qx"], tr["qy"], tr["qz"], tr["qw"])
            T[:3, 3] = (tr["x"], tr["y"], tr["z"])
            with pose.get_lock():
                pose[:16] = T.ravel().tolist()
                pose[16] = float(tr.get("t", sim.time))
                pose[17] = float(tr.get("host_time_ns", 0))
                pose[18] = 1.0

        publish()
        T0 = sim.vehicle.T_world_base
        conn.send(
            {
                "ok": True,
                "serial_port": sim.serial_port,
                "can_channel": sim.can_channel,
                "T_world_base": np.asarray(T0).tolist(),
                "centreline": world.route(0.25).tolist(),
                "truth": world.truth(),
                "tilt_bias": list(sim.vehicle.tilt_bias),  # (pitch, roll) rad the twin's tilt sensor reads high
            }
        )
        while not stop.wait(0.004):
            if _parent_gone(ppid) or not sim.running:
                break
            publish()
        if sim.error is not None:
            log.error("simulation stopped: %s", sim.error)
    except BaseException as err:  # reported to the parent as one line
        with contextlib.suppress(Exception):
            conn.send({"ok": False, "error": f"{type(err).__name__}: {err}"})
    finally:
        if sim is not None:
            sim.stop()


def _kinect_main(world_map, seed, T_base_kinect, color, color_scale, pose, conn, stop, ppid) -> None:
    """Child process: the simulated Kinect v2 rendering at the pose the physics process publishes."""
    from ..hil_mocks.kinect_server import KinectServer
    from ..hil_mocks.kinect_sim import KinectSim

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s kinect twin: %(message)s")
    with contextlib.suppress(OSError):
        # rendering is the only twin without a deadline (a real Kinect has its own hardware): on a
        # 2-core machine it must not starve the 1 kHz physics or the PC's 50 Hz heartbeat
        os.nice(10)
    server = None
    try:
        world = _world(world_map)
        renderer = KinectSim(world, T_base_kinect=np.asarray(T_base_kinect), seed=seed, color=color,
                             color_scale=color_scale)  # fmt: skip

        def pose_source() -> tuple[np.ndarray, float]:
            with pose.get_lock():
                vals = list(pose)
            if vals[18] != 1.0:
                raise RuntimeError("no pose from the physics twin yet")
            return np.asarray(vals[:16]).reshape(4, 4), vals[16]

        server = KinectServer(renderer, pose_source, pacing="wall", rate=30.0, listen="127.0.0.1:0")
        server.start()
        conn.send({"ok": True, "address": server.address})
        while not stop.wait(0.2):
            if _parent_gone(ppid):
                break
    except BaseException as err:
        with contextlib.suppress(Exception):
            conn.send({"ok": False, "error": f"{type(err).__name__}: {err}"})
    finally:
        if server is not None:
            server.stop()


class GroundTruthTail:
    """Reads new samples of a growing ``tunnelbot-groundtruth/1`` file: (host ns, T_world_base)."""

    def __init__(self, path: str | Path, every: int = 1) -> None:
        self.path = Path(path)
        self.every = max(1, int(every))
        self._offset = 0
        self._buf = b""
        self._cols: dict[str, int] | None = None
        self._n = 0

    def poll(self) -> list[tuple[int, np.ndarray]]:
        from ..hil_mocks.groundtruth import matrix_from_quat

        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except FileNotFoundError:
            return []
        self._offset += len(data)
        self._buf += data
        lines = self._buf.split(b"\n")
        self._buf = lines.pop()
        out = []
        for raw in lines:
            line = raw.decode("utf-8", "replace").strip()
            if not line or line.startswith("#"):
                continue
            parts = line.split(",")
            if self._cols is None:
                self._cols = {name: i for i, name in enumerate(parts)}
                continue
            self._n += 1
            if self._n % self.every:
                continue
            c = self._cols
            try:
                t_ns = int(parts[c["host_time_ns"]])
                q = [float(parts[c[k]]) for k in ("qx", "qy", "qz", "qw")]
                T = np.eye(4)
                T[:3, :3] = matrix_from_quat(*q)
                T[:3, 3] = [float(parts[c[k]]) for k in ("x", "y", "z")]
            except (KeyError, ValueError, IndexError):
                continue
            if t_ns > 0:
                out.append((t_ns, T))
        return out


@dataclass
class Twins:
    """The twins of the whole robot in two child processes; a context manager.

    ``serial_port`` / ``can_channel`` / ``kinect_address`` are what a user would pass to
    ``tunnelbot scan``; ``T_world_base0`` is the vehicle's true start pose, ``centreline``
    the world's centre (N, 3) and ``truth`` the world truth (debris volumes, sections...).
    The children are started with ``multiprocessing``'s ``spawn`` (a clean interpreter, no
    forked threads), so a script using this needs the ``if __name__ == "__main__":`` guard.
    """

    world_map: dict
    seed: int = 1
    workdir: Path | None = None
    color: bool = True
    color_scale: float = 0.25
    start_timeout: float = 90.0
    serial_port: str = ""
    can_channel: str = ""
    kinect_address: str = ""
    T_world_base0: np.ndarray | None = None
    centreline: np.ndarray | None = None
    truth: dict = field(default_factory=dict)
    ground_truth_path: Path | None = None
    _procs: list = field(default_factory=list)
    _stop: Any = None

    def start(self) -> Twins:
        from .config import load_config

        ctx = mp.get_context("spawn")
        workdir = Path(self.workdir) if self.workdir is not None else Path.cwd()
        self.ground_truth_path = workdir / "groundtruth.gt.csv"
        pose = ctx.Array("d", _POSE_SLOTS, lock=True)
        self._stop = ctx.Event()
        T_bk = load_config().sensors.kinect.matrix().tolist()
        ppid = os.getpid()
        a_parent, a_child = ctx.Pipe(duplex=False)
        b_parent, b_child = ctx.Pipe(duplex=False)
        phys = ctx.Process(target=_physics_main, name="tunnelbot-twins-boards", daemon=True,
                           args=(self.world_map, self.seed, str(self.ground_truth_path), pose, b_child, self._stop,
                                 ppid))  # fmt: skip
        kin = ctx.Process(target=_kinect_main, name="tunnelbot-twins-kinect", daemon=True,
                          args=(self.world_map, self.seed, T_bk, self.color, self.color_scale, pose, a_child,
                                self._stop, ppid))  # fmt: skip
        self._procs = [phys, kin]
        for p in self._procs:
            p.start()
        try:
            boards = self._wait(b_parent, phys, "boards")
            kinect = self._wait(a_parent, kin, "Kinect")
        except BaseException:
            self.stop()
            raise
        self.serial_port = boards["serial_port"]
        self.can_channel = boards["can_channel"]
        self.T_world_base0 = np.asarray(boards["T_world_base"], dtype=float)
        self.centreline = np.asarray(boards["centreline"], dtype=float)
        self.truth = boards["truth"]
        self.tilt_bias = tuple(boards["tilt_bias"])
        self.kinect_address = kinect["address"]
        return self

    def _wait(self, conn, proc, what: str) -> dict:
        deadline = time.monotonic() + self.start_timeout
        while time.monotonic() < deadline:
            if conn.poll(0.1):
                msg = conn.recv()
                if not msg.get("ok"):
                    raise DemoError(f"twins: the simulated {what} did not start: {msg.get('error')}")
                return msg
            if not proc.is_alive():
                raise DemoError(f"twins: the simulated {what} process exited with code {proc.exitcode}")
        raise DemoError(f"twins: the simulated {what} did not start within {self.start_timeout:g} s")

    def stop(self) -> None:
        if self._stop is not None:
            self._stop.set()
        for p in self._procs:
            p.join(timeout=10.0)
            if p.is_alive():
                p.terminate()
                p.join(timeout=5.0)
        self._procs = []

    def __enter__(self) -> Twins:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def route(
        self,
        *,
        speed: float | None = 0.5,
        scan_spacing: float = 1.0,
        end_margin: float = 1.0,
        look_back_every: float | None = None,
    ):
        """The route along the centreline from abreast of the start pose, anchored at the true start pose."""
        from .route import route_from_centreline

        T = self.T_world_base0
        yaw = math.atan2(T[1, 0], T[0, 0])
        return route_from_centreline(
            self.centreline,
            start_xy_yaw=(float(T[0, 3]), float(T[1, 3]), yaw),
            start_z=float(T[2, 3]),
            spacing=0.5,
            end_margin=end_margin,
            name="demo roadway centreline",
            speed=speed,
            capture="stop-and-scan",
            scan_spacing=scan_spacing,
            flippers=FLIPPERS_RAISED,
            look_back_every=look_back_every,
        )
