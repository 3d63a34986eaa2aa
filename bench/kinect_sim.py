"""Frames per second of the simulated Kinect v2 renderer (hil_mocks.kinect_sim) at full resolution.

Renders from poses along the roadway world (configs/worlds/roadway.yaml): depth+IR only, and
depth+IR+color with the color ray-cast at 480x270, 640x360 (the default) and 960x540 (and,
with --full, at 1920x1080) and upsampled to 1920x1080. Prints per-frame medians of wall time,
the fastest frame (closest to a quiet machine: the machine is shared) and the process CPU time
(all threads; the ray caster uses every core), plus the renderer's set-up cost. Also times the
1 kHz vehicle physics step for the real-time budget.

    .venv/bin/python bench/kinect_sim.py [--frames N] [--world FILE] [--full]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np
from tunnelbot.hil_mocks.errors import SimError
from tunnelbot.hil_mocks.kinect_sim import KinectSim
from tunnelbot.hil_mocks.vehicle import TrackedVehicle, VehicleParams
from tunnelbot.hil_mocks.world import TunnelWorld
from tunnelbot.hil_mocks.world_config import load_world

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--world", default=str(ROOT / "configs" / "worlds" / "roadway.yaml"))
    ap.add_argument("--full", action="store_true", help="also render color at the full 1920x1080")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    world = TunnelWorld(load_world(args.world))
    build = time.perf_counter() - t0
    poses = []
    for s in np.linspace(3.0, world.length - 6.0, args.frames):
        try:
            veh = TrackedVehicle(VehicleParams(), world, seed=0, start_s=float(s))
        except SimError:  # that station is blocked by an obstacle: look from just before it
            veh = TrackedVehicle(VehicleParams(), world, seed=0, start_s=float(s) - 1.5)
        poses.append(veh.T_world_base)

    configs = [("depth+IR 512x424", {}, False)]
    for scale in (0.25, 1 / 3, 0.5) + ((1.0,) if args.full else ()):
        w, h = round(1920 * scale), round(1080 * scale)
        default = " (default)" if scale == 1 / 3 else ""
        label = "depth+IR+color 1920x1080" if scale == 1.0 else f"depth+IR+color {w}x{h}->1920x1080{default}"
        configs.append((label, {"color_scale": scale}, True))
    rows = []
    setup = None
    for label, kw, color in configs:
        t = time.perf_counter()
        ks = KinectSim(world, seed=0, color=color, **kw)
        if setup is None:
            setup = time.perf_counter() - t
        ks.render(poses[0], 0.0)  # warm-up
        wall, cpu = [], []
        for k, T in enumerate(poses):
            t, c = time.perf_counter(), time.process_time()
            ks.render(T, 0.033 * k)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        med = statistics.median(wall)
        rows.append((label, med * 1000, min(wall) * 1000, statistics.median(cpu) * 1000, 1 / med))
    t = time.perf_counter()
    KinectSim(world, seed=0)
    setup_cached = time.perf_counter() - t

    veh = TrackedVehicle(VehicleParams(), world, seed=0, start_s=3.0)
    n = 5000
    t = time.perf_counter()
    for k in range(n):
        veh.step(0.001, 6.0, 6.5 + 0.5 * np.sin(k / 500), (0.0, 0.0, 0.0, 0.0))
        if k % 10 == 0:
            veh.range_true()
    step_us = (time.perf_counter() - t) / n * 1e6

    print(f"world: {Path(args.world).name}, {len(world.mesh_legacy().triangles)} triangles, built in {build:.2f} s")
    print(f"machine: {os.cpu_count()} cores, load average {load0:.1f} -> {os.getloadavg()[0]:.1f}; {args.frames} poses")
    print(f"renderer set-up: {setup:.2f} s first (ray tables, texture tables), {setup_cached * 1000:.0f} ms cached")
    print()
    print(f"| {'renderer (full-resolution output)':48s} | median ms | min ms | CPU ms | fps   |")
    print(f"|{'-' * 50}|-----------|--------|--------|-------|")
    for label, ms, mn, cpu, fps in rows:
        print(f"| {label:48s} | {ms:9.0f} | {mn:6.0f} | {cpu:6.0f} | {fps:5.2f} |")
    print()
    rt = 1000 / step_us
    print(f"vehicle physics: {step_us:.0f} us per 1 ms step (range ray cast every 10 ms) = {rt:.1f}x real time")


if __name__ == "__main__":
    main()
