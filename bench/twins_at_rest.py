"""The twins at rest: creep, encoder drift and current of an idle robot, the swing of a stalled arm, step cost.

On the simulation clock (``realtime=False``, ticks stepped by hand), so the machine's load does
not change the physics; only the last column (CPU µs per 1 ms physics step, median of 7 blocks)
depends on the machine. Per world seed:

* idle: no PC, nothing commanded, for ``--seconds`` (34 s: the span the issue measured) on the
  default roadway: sprocket travel, body travel, the largest encoder change and the largest
  current of any motor after the first second;
* stall: the front arms driven down to -1.4 rad into the floor at the 8 A limit; of the arms
  stalled at the limit after 2.5 s, the largest encoder swing within any 250 ms window over
  the next 2 s ("-": none stalled, both reached the target).

    .venv/bin/python bench/twins_at_rest.py [--seeds N] [--seconds S]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import serial
from tunnelbot.firmware_protocol import codec
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.hil_mocks.sim_config import SimConfig
from tunnelbot.hil_mocks.simulation import Simulation


def _sim(seed: int, gt: Path) -> Simulation:
    import dataclasses

    return Simulation(dataclasses.replace(SimConfig(), watchdog_timeout=10.0), seed=seed, realtime=False,
                      ground_truth_path=gt).open()  # fmt: skip


def idle(seed: int, seconds: float, gt: Path) -> dict[str, float]:
    sim = _sim(seed, gt)
    try:
        for _ in range(100):  # boot; the pose settles
            sim.tick()
        t0, c0 = sim.truth(), sim.bank.encoder_counts.copy()
        peak_current, cpu = 0.0, []
        n = round((seconds - 1.0) / (sim.tick_steps * sim.dt))
        block = max(1, n // 7)
        for k in range(n):
            if k % block == 0:
                start = time.process_time()
            sim.tick()
            peak_current = max(peak_current, float(np.abs(sim.bank.current).max()))
            if k % block == block - 1:
                cpu.append((time.process_time() - start) / (block * sim.tick_steps) * 1e6)
        t1 = sim.truth()
        return {
            "pitch": t0["pitch"],
            "sprocket": max(
                abs(t1["sprocket_left"] - t0["sprocket_left"]), abs(t1["sprocket_right"] - t0["sprocket_right"])
            ),
            "travel_mm": 1000 * math.hypot(t1["x"] - t0["x"], t1["y"] - t0["y"]),
            "enc": int(np.abs(sim.bank.encoder_counts - c0).max()),
            "current": peak_current,
            "cpu_us": statistics.median(cpu),
        }
    finally:
        sim.stop()


def stall(seed: int, gt: Path) -> tuple[int | None, float]:
    """(largest 250 ms encoder swing of a front arm stalled at its limit (None: none stalled), the current)."""
    sim = _sim(seed, gt)
    ser = serial.Serial(sim.serial_port, sim.config.baudrate, timeout=0)
    seq = 0

    def send(msg: object) -> None:
        nonlocal seq
        ser.write(codec.encode_frame(msg, seq))
        seq += 1
        time.sleep(0.001)

    def ticks(n: int) -> None:
        for i in range(n):
            if i % 5 == 0:
                send(m.Heartbeat(sender_time=1, echo_time=0))
            sim.tick()
            ser.reset_input_buffer()

    try:
        ticks(20)
        send(m.Hello(board_kind=m.BoardKind.SIMULATOR, board_id=0, firmware_version="bench", uptime=0.0))
        ticks(5)
        pos, vel = m.ControlMode.POSITION, m.ControlMode.VELOCITY
        send(m.MotorTargets(track_mode=(vel, vel), track_velocity=(0.0, 0.0), flipper_mode=(pos,) * 4,
                            flipper_target=(-1.4, -1.4, 0.0, 0.0)))  # fmt: skip
        ticks(250)
        limit = sim.bank.i_max
        stalled = [i for i in (2, 3) if abs(sim.bank.current[i]) >= 0.98 * limit[i]]  # an arm that got there is not
        swing = 0
        for _ in range(8):  # 2 s in 250 ms windows
            lo = hi = sim.bank.encoder_counts.copy()
            for _ in range(25):
                ticks(1)
                lo, hi = np.minimum(lo, sim.bank.encoder_counts), np.maximum(hi, sim.bank.encoder_counts)
            swing = max([swing, *(int(hi[i] - lo[i]) for i in stalled)])
        return (swing if stalled else None), float(np.abs(sim.bank.current[stalled or [2, 3]]).max())
    finally:
        ser.close()
        sim.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=34.0)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    head = (f"{'seed':>4} {'floor pitch':>11} {'sprocket rad':>12} {'travel mm':>9} {'enc ticks':>9} "
            f"{'I rest A':>8} {'stall swing/250ms':>17} {'I stall A':>9} {'CPU us/step':>11}")  # fmt: skip
    print(f"idle {args.seconds:g} s with no command; stall: front arms to -1.4 rad at the 8 A limit")
    print(head)
    with tempfile.TemporaryDirectory(prefix="bench-twins-") as tmp:
        gt = Path(tmp) / "gt.csv"
        for seed in range(args.seeds):
            r = idle(seed, args.seconds, gt)
            swing, i_stall = stall(seed, gt)
            sw = "-" if swing is None else str(swing)
            print(f"{seed:>4} {r['pitch']:>11.4f} {r['sprocket']:>12.3f} {r['travel_mm']:>9.1f} {r['enc']:>9d} "
                  f"{r['current']:>8.2f} {sw:>17} {i_stall:>9.2f} {r['cpu_us']:>11.0f}")  # fmt: skip
    print(f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f} (2 cores, shared machine)")


if __name__ == "__main__":
    main()
