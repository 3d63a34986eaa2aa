"""Frames per second of the simulated Kinect v2 renderer (hil_mocks.kinect_sim) at full resolution.

Renders from poses along the roadway world (configs/worlds/roadway.yaml), depth+IR only and
depth+IR+color (color ray-cast at 0.5 and 1.0 of 1920x1080, then upsampled), and prints
median frame times. Also times the 1 kHz vehicle physics step for the real-time budget.

    .venv/bin/python bench/kinect_sim.py [--frames N] [--world FILE]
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
from tunnelbot.hil_mocks.world import TunnelWorld, load_world

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--world", default=str(ROOT / "configs" / "worlds" / "roadway.yaml"))
    args = ap.parse_args()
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

    rows = []
    for label, kw, color in (
        ("depth+IR 512x424", {}, False),
        ("depth+IR+color (color at 960x540 -> 1920x1080)", {"color_scale": 0.5}, True),
        ("depth+IR+color (color at 1920x1080)", {"color_scale": 1.0}, True),
    ):
        ks = KinectSim(world, seed=0, color=color, **kw)
        ks.render(poses[0], 0.0)  # warm-up
        times = []
        for k, T in enumerate(poses):
            t = time.perf_counter()
            ks.render(T, 0.033 * k)
            times.append(time.perf_counter() - t)
        med = statistics.median(times)
        rows.append((label, med * 1000, 1 / med))

    veh = TrackedVehicle(VehicleParams(), world, seed=0, start_s=3.0)
    n = 5000
    t = time.perf_counter()
    for k in range(n):
        veh.step(0.001, 6.0, 6.5 + 0.5 * np.sin(k / 500), (0.0, 0.0, 0.0, 0.0))
        if k % 10 == 0:
            veh.range_true()
    step_us = (time.perf_counter() - t) / n * 1e6

    print(f"world: {Path(args.world).name}, {len(world.mesh_legacy().triangles)} triangles, built in {build:.2f} s")
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; {args.frames} poses")
    print()
    print(f"| {'renderer (full-resolution output)':48s} | median ms/frame | fps   |")
    print(f"|{'-' * 50}|-----------------|-------|")
    for label, ms, fps in rows:
        print(f"| {label:48s} | {ms:15.0f} | {fps:5.2f} |")
    print()
    rt = 1000 / step_us
    print(f"vehicle physics: {step_us:.0f} us per 1 ms step (range ray cast every 10 ms) = {rt:.1f}x real time")


if __name__ == "__main__":
    main()
