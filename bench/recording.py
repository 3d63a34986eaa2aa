"""Recording write/read throughput at Kinect v2 resolution: does capture keep up with 30 Hz here?

Writes N frames (depth 512x424 float32 mm, IR 512x424 float32, color 1920x1080 BGR) plus
100 Hz odometry/telemetry through :class:`RecordingWriter` in several configurations and
prints a table: median and p90 time per ``write_frame`` (what the capture loop pays) and its
median CPU time (what it costs whatever else the machine is doing),
frames/s and MB/s sustained, file MB per frame, depth PNG compression ratio, fsync cost,
and read-back frames/s (every chunk's CRC checked). Depth and color are real Kinect frames from
``../shared/data/7scenes-kitchen-a`` when present (color upscaled to 1080p), otherwise a
synthetic tunnel-like depth with 1.5 mm noise and a textured color image.

    .venv/bin/python bench/recording.py [--frames 60] [--dir /tmp]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from tunnelbot.drivers.camera import KinectFrame
from tunnelbot.drivers.recording import RecordingReader, RecordingWriter

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "7scenes-kitchen-a"


def source_frames(n_src: int = 8) -> tuple[list[np.ndarray], list[np.ndarray], str]:
    """Depth (424,512) float32 mm and color (1080,1920,3) images to cycle through."""
    depths, colors = [], []
    files = sorted(DATA.glob("frame-*.depth.png"))[:n_src] if DATA.is_dir() else []
    if files:
        for f in files:
            raw = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            d = raw.astype(np.float32)
            d[raw == 65535] = 0
            depths.append(cv2.resize(d, (512, 424), interpolation=cv2.INTER_NEAREST))
            c = cv2.imread(str(f).replace(".depth.png", ".color.jpg"), cv2.IMREAD_COLOR)
            colors.append(cv2.resize(c, (1920, 1080), interpolation=cv2.INTER_LINEAR))
        return depths, colors, f"7-Scenes kitchen ({len(files)} frames, resized to Kinect v2)"
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:424, 0:512]
    for i in range(n_src):
        # a horizontal-cylinder roadway seen along its axis: depth grows towards the centre
        r = np.hypot((u - 256) / 256.0, (v - 212) / 212.0) + 0.05
        d = np.clip(1500.0 / r, 500, 4500) + rng.normal(0, 1.5, r.shape) + 20 * i
        d[rng.random(d.shape) < 0.05] = 0
        depths.append(np.rint(d).astype(np.float32))
        c = (rng.random((270, 480, 3)) * 255).astype(np.uint8)
        colors.append(cv2.resize(cv2.GaussianBlur(c, (0, 0), 2), (1920, 1080)))
    return depths, colors, "synthetic tunnel depth (1.5 mm noise) + textured color"


def configs_index(cfg: dict) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in cfg["name"])[:40]


def run(cfg: dict, n: int, base: Path, depths, colors) -> dict:
    path = base / f"bench-rec-{configs_index(cfg)}"
    shutil.rmtree(path, ignore_errors=True)
    kw = {k: v for k, v in cfg.items() if k != "name"}
    rng = np.random.default_rng(1)
    ir = (rng.random((424, 512), dtype=np.float32) * 3000).astype(np.float32)
    times, cpu = [], []
    t_host = time.monotonic_ns()
    w = RecordingWriter(path, reserve_bytes=0, config_yaml="name: bench\n", **kw)
    w.open()
    t0 = time.perf_counter()
    for i in range(n):
        t_host += 33_333_333
        for k in range(3):  # 100 Hz odometry + telemetry between frames
            tk = t_host - 30_000_000 + k * 10_000_000
            w.write_odometry(tk, np.eye(4), np.eye(6) * 1e-4)
            w.write_telemetry(tk, {"left": i * 3 + k, "right": -i, "pitch": 0.01, "range": 2.5})
        f = KinectFrame(
            depth=depths[i % len(depths)],
            ir=ir,
            color=colors[i % len(colors)],
            device_timestamp=i * 267,
            sequence=i,
            host_time_ns=t_host,
        )
        s, c = time.perf_counter(), time.process_time()
        w.write_frame(f, np.eye(4), np.eye(6))
        times.append(time.perf_counter() - s)
        cpu.append(time.process_time() - c)  # what a loaded machine's other work does not add
    w.close()
    wall = time.perf_counter() - t0
    size = w.stats.bytes  # over every file of a split recording
    s = time.perf_counter()
    with RecordingReader(path) as r:
        nread = sum(1 for _ in r.frames())
    read_s = time.perf_counter() - s
    assert nread == n
    shutil.rmtree(path, ignore_errors=True)
    times.sort()
    return {
        "name": cfg["name"],
        "median_ms": statistics.median(times) * 1e3,
        "cpu_ms": statistics.median(cpu) * 1e3,
        "p90_ms": times[int(0.9 * (len(times) - 1))] * 1e3,
        "fps": n / wall,
        "mbps": size / wall / 1e6,
        "mb_per_frame": size / n / 1e6,
        "depth_ratio": w.stats.raw_depth_bytes / max(1, w.stats.stored_depth_bytes),
        "fsync_ms": (w.stats.fsync_seconds / max(1, w.stats.fsyncs)) * 1e3,
        "fsyncs": w.stats.fsyncs,
        "read_fps": n / read_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--dir", default=tempfile.gettempdir(), help="where to write (the disk you will record to)")
    args = ap.parse_args()
    depths, colors, what = source_frames()
    base = Path(args.dir)
    configs = [
        {"name": "default: raw bgr8 + PNG depth, fsync 0.25 s"},
        {"name": "fsync every frame", "fsync_interval": 0.0},
        {"name": "fsync every 1 s", "fsync_interval": 1.0},
        {"name": "no fsync (flush only)", "fsync_interval": 1e9},
        {"name": "color JPEG q95", "color": "jpeg"},
        {"name": "zstd chunks", "compression": "zstd"},
        {"name": "depth raw float32", "depth": "raw"},
        {"name": "depth only (no color/IR)", "color": "none", "ir": False},
        {"name": "split every 64 MB", "split_bytes": 64 << 20},
    ]
    rows = [run(c, args.frames, base, depths, colors) for c in configs]
    print(f"recording bench: {args.frames} frames per row, {what}, writing to {base}")
    print("budget at 30 Hz: 33.3 ms per frame (write_frame runs in the capture loop)\n")
    hdr = (
        f"{'configuration':<42} {'med ms':>7} {'p90 ms':>7} {'cpu ms':>7} {'frames/s':>8} {'MB/s':>7} {'MB/frm':>7}"
        f" {'depth x':>7} {'fsync ms':>8} {'read f/s':>8}"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(
            f"{r['name']:<42} {r['median_ms']:7.1f} {r['p90_ms']:7.1f} {r['cpu_ms']:7.1f} {r['fps']:8.1f}"
            f" {r['mbps']:7.1f} {r['mb_per_frame']:7.2f} {r['depth_ratio']:7.2f} {r['fsync_ms']:8.2f}"
            f" {r['read_fps']:8.1f}"
        )
    d = rows[0]
    print(
        f"\ndefault keeps up with 30 Hz: {'yes' if d['median_ms'] < 33.3 else 'NO'}"
        f" (median {d['median_ms']:.1f} ms = {d['median_ms'] / 33.3:.0%} of the frame budget);"
        f" 1 h at 30 Hz = {d['mb_per_frame'] * 30 * 3600 / 1e3:.0f} GB"
        f" ({rows[4]['mb_per_frame'] * 30 * 3600 / 1e3:.0f} GB with JPEG color)"
    )


if __name__ == "__main__":
    main()
