"""``tunnelbot status --robot ADDR``: live telemetry, link health, odometry and safety state.

On a terminal the block is redrawn in place; piped, one block is printed per refresh (or
one only with ``--once``; ``--json`` prints it as one JSON object per refresh). The robot
is only watched: no motor targets are sent.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import TYPE_CHECKING

from .arguments import number
from .robot_options import add_robot_options, config_from_args

if TYPE_CHECKING:
    from .robot import RobotStatus

MOTORS = ("left", "right", "fl", "fr", "rl", "rr")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="live telemetry, link health, odometry and safety state of the robot")
    add_robot_options(p)
    p.add_argument(
        "--rate",
        type=number(0, 100, lo_open=True, unit="Hz"),
        default=5.0,
        metavar="HZ",
        help="refresh rate (default 5 Hz)",
    )
    p.add_argument(
        "--duration",
        type=number(0, 1e7, lo_open=True, unit="s"),
        metavar="S",
        help="stop after S seconds (default: until Ctrl-C)",
    )
    p.add_argument("--once", action="store_true", help="print one snapshot after the first telemetry and exit")
    p.add_argument("--json", action="store_true", help="JSON instead of text")
    p.set_defaults(func=run)


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e3:.2f} ms"


def format_status(st: RobotStatus, address: str) -> list[str]:
    """The status block as lines (also used by ``tunnelbot drive``)."""
    lines = []
    h = st.hello
    if h is not None:
        kind = getattr(h.board_kind, "name", h.board_kind)
        lines.append(f"robot   {address}  {str(kind).lower()} firmware {h.firmware_version}  spec {h.spec_hash:08x}")
    ln = st.link
    lines.append(
        f"link    {'up' if ln.connected else 'DOWN'}  rx {ln.frames_rx} tx {ln.frames_tx}  crc {ln.crc_errors} "
        f"dropped {ln.dropped} lost {ln.lost_frames} (gaps {ln.seq_gaps})  reconnects {ln.reconnects} "
        f"resets {ln.board_resets}"
    )
    lines.append(
        f"latency ack {_ms(ln.ack_median)} (p99 {_ms(ln.ack_p99)})  heartbeat echo {_ms(ln.rtt_median)}  "
        f"retries {ln.retries} timeouts {ln.timeouts}"
    )
    t = st.telemetry
    if t is None:
        lines.append("telem   (none yet)")
    else:
        flags = "|".join(f.name.lower() for f in type(t.status) if f in t.status) or "-"
        lines.append(f"telem   board t {t.board_time_us / 1e6:.3f} s  status {flags}")
        lines.append(
            f"tracks  v {t.track_velocity[0]:+.3f} {t.track_velocity[1]:+.3f} m/s  "
            f"flippers {' '.join(f'{math.degrees(a):+.1f}' for a in t.flipper_angle)} deg"
        )
        lines.append("current " + " ".join(f"{n} {c:+.2f}" for n, c in zip(MOTORS, t.current, strict=False)) + " A")
        tilt = "-" if t.pitch is None else f"pitch {math.degrees(t.pitch):+.1f} roll {math.degrees(t.roll):+.1f} deg"
        rng = "-" if t.range is None else f"{t.range:.2f} m"
        lines.append(f"sensors tilt {tilt}  range {rng}")
    p = st.pose
    if p is None:
        lines.append("odom    (none yet)")
    else:
        x, y, z = p.position
        sx, sy = math.sqrt(max(p.covariance[0, 0], 0)), math.sqrt(max(p.covariance[1, 1], 0))
        lines.append(
            f"odom    x {x:+.3f} y {y:+.3f} z {z:+.3f} m  yaw {math.degrees(p.yaw):+.1f} deg  "
            f"dist {p.distance:.2f} m  sigma xy {sx:.3f} {sy:.3f} m  v {p.v:+.2f} m/s"
        )
    o = st.odometry_stats
    lines.append(
        f"        samples {o.get('samples', 0)} resets {o.get('resets', 0)} gaps {o.get('gaps', 0)} "
        f"late {o.get('late', 0)} discontinuities {o.get('discontinuities', 0)}"
    )
    lines.append(f"safety  {'OK' if st.safety_ok else 'STOP'}: {st.safety}")
    return lines


def status_dict(st: RobotStatus, address: str) -> dict:
    t, p, ln = st.telemetry, st.pose, st.link
    return {
        "address": address,
        "link": {k: getattr(ln, k) for k in ln.__dataclass_fields__},
        "telemetry": None
        if t is None
        else {
            "board_time_us": t.board_time_us,
            "host_time_ns": t.host_time_ns,
            "encoder": list(t.encoder),
            "track_velocity": list(t.track_velocity),
            "flipper_angle": list(t.flipper_angle),
            "current": list(t.current),
            "pitch": t.pitch,
            "roll": t.roll,
            "range": t.range,
            "status": int(t.status),
        },
        "pose": None
        if p is None
        else {
            "t_ns": p.t_ns,
            "T_world_base": p.T_world_base.tolist(),
            "covariance_diag": [float(p.covariance[i, i]) for i in range(6)],
            "distance": p.distance,
        },
        "odometry": st.odometry_stats,
        "safety": {"ok": st.safety_ok, "state": st.safety},
    }


def run(args: argparse.Namespace) -> int:
    from .robot import Robot

    cfg = config_from_args(args)
    address = cfg.devices.host_serial
    tty = sys.stdout.isatty() and not args.json
    period = 1.0 / max(args.rate, 0.1)
    with Robot.open(cfg, address, control=False, handshake_timeout=args.timeout) as robot:
        robot.wait_for_telemetry(max(2.0, 2 * args.timeout))
        end = None if args.duration is None else time.monotonic() + args.duration
        drawn = 0
        while True:
            st = robot.status()
            if args.json:
                print(json.dumps(status_dict(st, address)), flush=True)
            else:
                lines = format_status(st, address)
                if tty and drawn:
                    sys.stdout.write(f"\x1b[{drawn}F\x1b[J")  # back to the block's first line, clear below
                sys.stdout.write("\n".join(lines) + "\n")
                if not tty:
                    sys.stdout.write("\n")
                sys.stdout.flush()
                drawn = len(lines)
            if args.once or (end is not None and time.monotonic() >= end):
                return 0
            time.sleep(period)
