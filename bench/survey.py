"""Survey accuracy on the demo worlds, as a surveyor reads it: tied at the start station.

For each seed, a stop-and-scan survey of ``demo_world(length, seed)`` is simulated faster than
real time (``robot/survey_sim.py``: the twins' vehicle physics, the robot's own odometry,
controller, braking and levelling spin, the simulated Kinect), reconstructed with the library
call ``recon.pipeline.reconstruct`` at the demo's settings, and compared with the truth. Printed
per seed: the levelling spin's bias against the twin's, and for the fused trajectory, the
levelled wheels and the raw wheels: the start-anchored end error (cm and % of distance), the
height error at the end and the gradient error, and the KITTI-style error over 10 m segments.
The targets of the survey-accuracy issue are checked in the last columns.

    .venv/bin/python bench/survey.py --seeds 1-8 --length 24
    .venv/bin/python bench/survey.py --seeds 1-8 --length 100
    .venv/bin/python bench/survey.py --seeds 3 --no-levelling       # what the spin buys
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from tunnelbot.recon.metrics import survey_errors
from tunnelbot.recon.pipeline import ReconConfig, reconstruct
from tunnelbot.robot.demo import recon_config
from tunnelbot.robot.route import Levelling
from tunnelbot.robot.survey_sim import simulate_survey
from tunnelbot.typed_yaml import from_mapping


def seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def row(name: str, e, odo_end: float | None) -> str:
    seg = e.segment(10.0)
    seg_t = "-" if seg is None else f"{seg.translation_percent:.2f}"
    third = "" if odo_end is None else ("yes" if e.end_error_m <= odo_end / 3 else "NO")
    end_pc, dz = e.end_error_percent or 0.0, 100 * e.end_height_error_m
    return (f"  {name:18s} {100 * e.end_error_m:7.1f} {end_pc:7.3f} {dz:+8.1f} {e.gradient_error_mm_per_m:+8.2f}"
            f" {100 * e.end_chainage_error_m:+8.1f} {seg_t:>7s}  {third}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1-8")
    ap.add_argument("--length", type=float, default=24.0, help="roadway length (m)")
    ap.add_argument("--no-levelling", action="store_true", help="no levelling spin (the gradient is not levelled)")
    args = ap.parse_args()
    lev = None if args.no_levelling else Levelling()
    cfg = from_mapping(ReconConfig, yaml.safe_load(recon_config(2)), source="demo reconstruct config")
    print(f"survey bench: demo worlds of {args.length:g} m, stop-and-scan every 0.5 m, 2 frames a stop,"
          f" {'no levelling' if lev is None else 'levelling spin at the start and every 100 m'}")  # fmt: skip
    hdr = (f"  {'trajectory':18s} {'end cm':>7s} {'end %':>7s} {'dz cm':>8s} {'mm/m':>8s} {'chain cm':>8s}"
           f" {'10m %':>7s}  <=1/3 wheels")  # fmt: skip
    summary = []
    for seed in seeds(args.seeds):
        t0 = time.perf_counter()
        s = simulate_survey(args.length, seed=seed, levelling=lev)
        res = reconstruct(lambda s=s: iter(s.frames), s.sensor, replace(cfg, prior="odometry"), odometry=s.odometry,
                          ground_truth=s.truth, levelling=s.levelling, fuse=False, source=f"seed {seed}")  # fmt: skip
        fused = survey_errors(res.after, s.truth)
        wheels = survey_errors(res.odometry, s.truth)
        raw = survey_errors(s.odometry, s.truth)
        b = np.array(s.tilt_bias)
        lv = "not levelled" if not s.levelling else (
            f"levelled: bias off by {1e3 * (s.levelling[0].applied_pitch - b[0]):+.2f},"
            f" {1e3 * (s.levelling[0].applied_roll - b[1]):+.2f} mrad")  # fmt: skip
        print(
            f"\nseed {seed}: {len(s.frames)} frames, {fused.distance_m:.1f} m; twin's tilt bias {1e3 * b[0]:+.1f},"
            f" {1e3 * b[1]:+.1f} mrad, {lv}{'; ' + '; '.join(s.notes) if s.notes else ''}"
            f"  (simulated in {s.seconds:.0f} s, reconstructed in {time.perf_counter() - t0 - s.seconds:.0f} s)"
        )
        print(hdr)
        print(row("fused (ours)", fused, wheels.end_error_m))
        print(row("levelled wheels", wheels, None))
        print(row("raw wheels", raw, None))
        ok = (fused.end_error_percent or 0) <= 0.1 and fused.end_error_m <= wheels.end_error_m / 3
        ok_h = abs(fused.end_height_error_m) <= 0.01 * fused.distance_m / 20
        seg = fused.segment(10.0)
        ok_seg = seg is None or seg.translation_percent <= 0.2
        bias_ok = bool(s.levelling) and max(abs(s.levelling[0].applied_pitch - b[0]),
                                            abs(s.levelling[0].applied_roll - b[1])) <= 1e-3  # fmt: skip
        summary.append((seed, ok, ok_h, ok_seg, bias_ok))
        sys.stdout.flush()
    print("\ntargets (end <= 0.1 % and <= 1/3 of the levelled wheels; height <= 1 cm per 20 m; 10 m segments <= 0.2 %;"
          " bias within 1 mrad)")  # fmt: skip
    for seed, ok, ok_h, ok_seg, bias_ok in summary:
        print(
            f"  seed {seed}: end {'met' if ok else 'MISSED'}, height {'met' if ok_h else 'MISSED'},"
            f" segments {'met' if ok_seg else 'MISSED'}, bias {'met' if bias_ok else 'MISSED'}"
        )
    n = len(summary)
    print(f"  met on all counts: {sum(all(x[1:]) for x in summary)} of {n} seeds")


if __name__ == "__main__":
    main()
