"""Simulated Kinect v2 throughput and per-frame undistortion + registration cost.

Part 1, transport: a ``KinectServer`` streams full-resolution frames (depth and IR
512x424 float32, color 1920x1080 BGR, 7.9 MB a frame) to a ``sim://`` client, over a
Unix socket and over loopback TCP. "max" lets the server go as fast as it can; "30 Hz"
is the pacing ``tunnelbot sim`` uses (does the client keep up, are frames dropped).
Latency is the client's receive time minus the server's send time (same host, both
``monotonic_ns``). The renderer is ``hil_mocks.kinect_sim.KinectSim`` in the default
tunnel world when that module exists (its render time is included), else a fixed frame
(transport only) — the table says which.

Part 2, geometry: ``recon.kinect_geometry.Registration`` on a full-resolution frame with
the real iai_kinect2 calibration numbers: undistortion only, registration without and
with the ±2-column occlusion filter, with the bigdepth z-buffer, and the libfreenect2
factory model.

Part 3, beside ours: libfreenect2's own C++ ``Registration`` (through our binding, when
``scripts/install-kinect.sh`` has built it) on the same frame and factory parameters, and
color decoding — libfreenect2's TurboJPEG processor fed through its replay device (the
path a USB device's JPEGs take, listener copy and our flip included) against ``cv2.imdecode``.

    .venv/bin/python bench/kinect.py [--frames 60] [--repeat 15]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from tunnelbot.drivers.camera import open_camera
from tunnelbot.hil_mocks.kinect_server import KinectServer
from tunnelbot.recon.kinect_geometry import ColorCamera, DepthCamera, FactoryColorParams, Registration

IR = DepthCamera(fx=366.948, fy=364.791, cx=242.986, cy=207.699, k1=0.0965581, k2=-0.282982, p1=1.589e-4,
                 p2=-5.075e-4, k3=0.105239)  # fmt: skip
COLOR = ColorCamera(fx=1059.95, fy=1053.93, cx=954.883, cy=523.739, k1=0.0562684, k2=-0.0741991, p1=1.425e-3,
                    p2=-1.695e-3, k3=0.0241077)  # fmt: skip


class FixedRenderer:
    """The same full-resolution frame every time: measures the transport alone."""

    def __init__(self) -> None:
        rng = np.random.default_rng(0)
        self.depth = rng.uniform(500, 4500, (424, 512)).astype(np.float32)
        self.ir = rng.uniform(0, 65535, (424, 512)).astype(np.float32)
        self.color = rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8)

    def render(self, T_world_base, t):
        return SimpleNamespace(depth=self.depth, ir=self.ir, color=self.color, time=t)


def real_renderer():
    """(renderer, pose source, label) for KinectSim in the default world, or None."""
    try:
        from tunnelbot.hil_mocks import kinect_sim, world, world_config
    except ImportError:
        return None
    try:
        w = world.TunnelWorld(world_config.WorldConfig())
        sim = kinect_sim.KinectSim(w)  # default mount, intrinsics and noise
        T = w.centerline(3.0)
    except Exception as err:  # the renderer's constructor is another engineer's; report, don't crash
        print(f"(KinectSim not usable here: {type(err).__name__}: {err})")
        return None
    return sim, T, "KinectSim (render included)"


def transport_row(renderer, pose, label: str, listen: str, rate: float, frames: int) -> dict:
    t0 = time.monotonic()
    with KinectServer(renderer, lambda: (pose, time.monotonic() - t0), listen=listen, rate=rate) as srv:
        with open_camera(srv.address, queue_size=8) as cam:
            cam.read(timeout=60)  # warm-up: connection set up, first render done
            stamps = []
            start = time.monotonic()
            for _ in range(frames):
                f = cam.read(timeout=60)
                stamps.append(f.host_time_ns)
            elapsed = time.monotonic() - start
            dropped = srv.stats.frames_dropped + cam.dropped
            render_ms = 1000 * srv.stats.render_seconds / max(1, srv.stats.frames_rendered)
    fps = frames / elapsed
    mb = (424 * 512 * 8 + 1080 * 1920 * 3) / 1e6
    intervals = np.diff(stamps) / 1e6
    return {
        "renderer": label,
        "socket": "unix" if listen.startswith("/") else "tcp",
        "pacing": "max" if rate >= 1000 else f"{rate:g} Hz",
        "fps": fps,
        "MB/s": fps * mb,
        "interval ms (med)": float(np.median(intervals)) if len(intervals) else float("nan"),
        "render ms": render_ms,
        "dropped": dropped,
    }


def latency_ms(listen: str, frames: int = 20) -> float:
    """Median send-to-receive latency of single requested frames (no queueing)."""
    import socket

    from tunnelbot.firmware_protocol import camera_stream as cs

    r = FixedRenderer()
    with KinectServer(r, lambda: (np.eye(4), 0.0), listen=listen, pacing="sim") as srv:
        target = srv.address[len("sim://") :]
        if target.startswith("/"):
            s = socket.socket(socket.AF_UNIX)
            s.connect(target)
        else:
            host, _, port = target.rpartition(":")
            s = socket.create_connection((host, int(port)))
        with contextlib.closing(s):
            cs.read_message(s)  # HELLO
            while srv.clients == 0:
                time.sleep(0.01)
            out = []
            for _ in range(frames):
                srv.request()
                h, _payload = cs.read_message(s)
                out.append((time.monotonic_ns() - h.server_time_ns) / 1e6)
    return statistics.median(out)


def median_ms(fn, repeat: int) -> float:
    """Median time of ``fn()`` over ``repeat`` calls after one warm-up call (ms)."""
    fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000 * statistics.median(ts)


def geometry_rows(repeat: int) -> list[tuple[str, float]]:
    rng = np.random.default_rng(1)
    v, u = np.mgrid[0:424, 0:512]
    depth = (1500.0 + 800.0 * np.sin(u / 40.0) * np.cos(v / 55.0) + rng.normal(0, 2, u.shape)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.03] = 0
    color = rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8)
    T = np.eye(4)
    T[:3, 3] = (0.052, 0.0005, -0.0009)
    rigid = Registration(IR, COLOR, T_depth_color=T, depth_shift=-0.0134)
    poly = {f"{a}_{b}": 0.0 for a in ("mx", "my") for b in ("x3y0", "x0y3", "x2y1", "x1y2", "x2y0", "x0y2", "x1y1")}
    fac = FactoryColorParams(fx=1081.37, fy=1081.37, cx=959.5, cy=539.5, shift_d=863.0, shift_m=52.0,
                             mx_x1y0=0.6515, mx_x0y1=0.005, mx_x0y0=0.1433, my_x1y0=-0.0055, my_x0y1=0.6418,
                             my_x0y0=0.018, **poly)  # fmt: skip
    factory = Registration(mirror_ir(), factory=fac)

    def timed(fn) -> float:
        return median_ms(fn, repeat)

    t_init = time.perf_counter()
    Registration(IR, COLOR, T_depth_color=T)
    init_ms = 1000 * (time.perf_counter() - t_init)
    return [
        ("Registration() set-up (maps, once per calibration)", init_ms),
        ("undistort depth (nearest neighbour)", timed(lambda: rigid.undistort(depth))),
        ("register, rigid model, no filter", timed(lambda: rigid.apply(depth, color, enable_filter=False))),
        ("register, rigid model, ±2-column filter", timed(lambda: rigid.apply(depth, color))),
        ("register + bigdepth z-buffer", timed(lambda: rigid.apply(depth, color, bigdepth=True))),
        ("register, libfreenect2 factory model + filter", timed(lambda: factory.apply(depth, color))),
    ]


def libfreenect2_rows(repeat: int) -> list[tuple[str, float]] | str:
    """libfreenect2's Registration and JPEG decoding beside ours, or why they cannot run here."""
    import cv2
    from tunnelbot.drivers.errors import DriverError
    from tunnelbot.drivers.freenect2_backend import Freenect2ReplaySource, import_binding, replay_frame_name

    try:
        fn2 = import_binding()
    except DriverError as err:
        return str(err)
    rng = np.random.default_rng(1)
    v, u = np.mgrid[0:424, 0:512]
    depth = (1500.0 + 800.0 * np.sin(u / 40.0) * np.cos(v / 55.0) + rng.normal(0, 2, u.shape)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.03] = 0
    poly = {f"{a}_{b}": 0.0 for a in ("mx", "my") for b in ("x3y0", "x0y3", "x2y1", "x1y2", "x2y0", "x0y2", "x1y1")}
    fac = dict(fx=1081.37, fy=1081.37, cx=959.5, cy=539.5, shift_d=863.0, shift_m=52.0, mx_x1y0=0.6515,
               mx_x0y1=0.005, mx_x0y0=0.1433, my_x1y0=-0.0055, my_x0y1=0.6418, my_x0y0=0.018, **poly)  # fmt: skip
    ir = {k: getattr(IR, k) for k in ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "p1", "p2")}
    # a smooth, lit-looking color image (a Kinect JPEG is ~0.2-0.5 MB, not noise)
    cv_, cu = np.mgrid[0:1080, 0:1920]
    base = 90 + 60 * np.sin(cu / 150.0) * np.cos(cv_ / 90.0)
    color = np.clip(np.stack([base, base * 0.9, base * 0.8], axis=2) + rng.normal(0, 4, (1080, 1920, 3)), 0, 255)
    color = color.astype(np.uint8)
    bgrx = np.ascontiguousarray(np.concatenate([color, np.full((1080, 1920, 1), 255, np.uint8)], axis=2))

    def timed(fn) -> float:
        return median_ms(fn, repeat)

    t0 = time.perf_counter()
    reg = fn2.Registration(ir, fac)
    init_ms = 1000 * (time.perf_counter() - t0)
    ours = Registration(IR, factory=FactoryColorParams(**fac), factory_mirrored=False)
    ok, jpg = cv2.imencode(".jpg", color, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    rows = [
        ("libfreenect2 Registration() set-up", init_ms),
        ("libfreenect2 undistortDepth", timed(lambda: reg.undistort(depth))),
        ("ours: undistort (same frame)", timed(lambda: ours.undistort(depth))),
        ("libfreenect2 apply, factory model + filter", timed(lambda: reg.apply(bgrx, depth, True))),
        ("ours: factory model + filter (same frame)", timed(lambda: ours.apply(depth, color))),
        (f"cv2.imdecode, {len(jpg) / 1e6:.2f} MB JPEG", timed(lambda: cv2.imdecode(jpg, cv2.IMREAD_COLOR))),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        n = max(10, repeat)
        files = []
        for i in range(n):
            p = Path(tmp) / replay_frame_name(1000 + 267 * i, i + 1)
            p.write_bytes(jpg.tobytes())
            files.append(str(p))
        src = Freenect2ReplaySource(files=tuple(files), ir_params=ir, color_params=fac, interval=0.0)
        stamps = []
        with open_camera("freenect2://", replay=src, queue_size=n) as cam:
            with contextlib.suppress(Exception):  # the end: a read that times out
                while len(stamps) < n:
                    cam.read(timeout=1.0)
                    stamps.append(time.perf_counter())
        got = len(stamps)
        # fed back to back: a frame decoded while the last was still unread replaces it (counted as lost)
        per = 1000 * (stamps[-1] - stamps[0]) / max(1, got - 1) if got > 1 else float("nan")
    rows.append((f"libfreenect2 JPEG -> backend frame, back to back ({got}/{n} read)", per))
    return rows


def mirror_ir() -> DepthCamera:
    from tunnelbot.recon.kinect_geometry import mirror_camera

    return mirror_camera(IR)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        sock = str(Path(tmp) / "kinect.sock")
        rows = []
        fixed = FixedRenderer()
        for listen in (sock, "127.0.0.1:0"):
            rows.append(transport_row(fixed, np.eye(4), "fixed frame (transport only)", listen, 1000.0, args.frames))
        rows.append(transport_row(fixed, np.eye(4), "fixed frame (transport only)", sock, 30.0, args.frames))
        real = real_renderer()
        if real is not None:
            sim, T, label = real
            rows.append(transport_row(sim, T, label, sock, 1000.0, max(10, args.frames // 3)))
            rows.append(transport_row(sim, T, label, sock, 30.0, max(10, args.frames // 3)))
        lat_unix = latency_ms(sock)
        lat_tcp = latency_ms("127.0.0.1:0")

    print("\nSimulated Kinect v2 over sim:// (full resolution, 7.9 MB/frame)")
    head = f"{'renderer':<30} {'socket':<6} {'pacing':<7} {'fps':>7} {'MB/s':>7} {'interval ms':>12} "
    head += f"{'render ms':>10} {'dropped':>8}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['renderer']:<30} {r['socket']:<6} {r['pacing']:<7} {r['fps']:>7.1f} {r['MB/s']:>7.0f}"
            f" {r['interval ms (med)']:>12.1f} {r['render ms']:>10.1f} {r['dropped']:>8d}"
        )
    print(f"send-to-receive latency of one frame (median): unix {lat_unix:.1f} ms, tcp {lat_tcp:.1f} ms")
    if real is None:
        print("(hil_mocks.kinect_sim not available: transport measured with a fixed frame only)")

    print(f"\nUndistortion + registration per 512x424 frame onto 1920x1080 color (median of {args.repeat})")
    g = geometry_rows(args.repeat)
    print(f"{'step':<52} {'ms':>8} {'fps':>8}")
    print("-" * 70)
    for name, ms in g:
        print(f"{name:<52} {ms:>8.1f} {1000 / ms:>8.1f}")

    print(f"\nlibfreenect2 (C++, through our binding) beside ours (median of {args.repeat})")
    lib = libfreenect2_rows(args.repeat)
    if isinstance(lib, str):
        print(f"(not measured: {lib})")
    else:
        print(f"{'step':<52} {'ms':>8} {'fps':>8}")
        print("-" * 70)
        for name, ms in lib:
            print(f"{name:<52} {ms:>8.1f} {1000 / ms:>8.1f}")


if __name__ == "__main__":
    main()
