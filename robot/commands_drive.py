"""``tunnelbot drive --robot ADDR``: keyboard teleop in the terminal, with the safety supervisor active.

Keys set a *sticky* request (a terminal reports key presses, not releases):
``w``/``↑`` faster forward, ``s``/``↓`` slower / reverse, ``a``/``←`` turn left more,
``d``/``→`` turn right more, space or ``x`` stop, ``e`` e-stop, ``c`` clear the e-stop and
latched stops, ``q`` quit (end of input too). The request is ramped at the configured
acceleration limits and gated by the supervisor; every stop is printed with its reason.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import sys
import time

from .arguments import number
from .robot_options import add_robot_options, config_from_args

HELP = "keys: w/s faster/slower  a/d left/right  space stop  e e-stop  c clear  q quit"
ARROWS = {"\x1b[A": "w", "\x1b[B": "s", "\x1b[D": "a", "\x1b[C": "d"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("drive", help="keyboard teleop (supervisor active)")
    add_robot_options(p)
    p.add_argument(
        "--step-v",
        type=number(0, 10, lo_open=True, unit="m/s"),
        default=0.1,
        metavar="M/S",
        help="speed change per key (default 0.1)",
    )
    p.add_argument(
        "--step-w",
        type=number(0, 20, lo_open=True, unit="rad/s"),
        default=0.2,
        metavar="RAD/S",
        help="turn change per key (default 0.2)",
    )
    p.add_argument(
        "--max-speed",
        type=number(0, 10, lo_open=True, unit="m/s"),
        metavar="M/S",
        help="cap below limits.max_linear_speed",
    )
    p.add_argument(
        "--deadman",
        type=number(0, 3600, unit="s"),
        default=0.0,
        metavar="S",
        help="stop when no key for S seconds (0 = off, default)",
    )
    p.add_argument("--duration", type=number(0, 1e7, lo_open=True, unit="s"), metavar="S", help="quit after S seconds")
    p.set_defaults(func=run)


@contextlib.contextmanager
def _keys(fd: int):
    """Character-at-a-time input from ``fd`` (cbreak on a terminal; a pipe as it is)."""
    if not os.isatty(fd):
        yield
        return
    import termios
    import tty

    old = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def parse_keys(buf: str) -> tuple[list[str], str]:
    """Split input into key names (arrows mapped to wasd); returns (keys, incomplete rest)."""
    keys: list[str] = []
    i = 0
    while i < len(buf):
        if buf[i] == "\x1b":
            seq = buf[i : i + 3]
            if len(seq) < 3:
                return keys, buf[i:]
            if seq in ARROWS:
                keys.append(ARROWS[seq])
            i += 3
            continue
        keys.append(buf[i])
        i += 1
    return keys, ""


def run(args: argparse.Namespace) -> int:
    from .robot import Robot

    cfg = config_from_args(args)
    lim = cfg.limits
    vmax = min(args.max_speed or lim.max_linear_speed, lim.max_linear_speed)
    wmax = lim.max_angular_speed
    fd = sys.stdin.fileno()
    out = sys.stdout
    tty_out = out.isatty()
    with Robot.open(cfg, cfg.devices.host_serial, handshake_timeout=args.timeout) as robot:
        robot.on_safety(lambda ev: out.write(("\r\x1b[K" if tty_out else "") + f"safety: {ev}\n"))
        robot.wait_for_telemetry(max(2.0, 2 * args.timeout))
        out.write(f"driving {cfg.devices.host_serial}  {HELP}\n")
        out.flush()
        v = w = 0.0
        pending = ""
        last_key = time.monotonic()
        end = None if args.duration is None else time.monotonic() + args.duration
        last_line = ""
        try:  # whatever ends the loop (q, end of input, Ctrl-C, SIGTERM), the motors stop first
            with _keys(fd):
                while end is None or time.monotonic() < end:
                    ready, _, _ = select.select([fd], [], [], 0.05)
                    quit_now = False
                    if ready:
                        data = os.read(fd, 64)
                        if not data:
                            break  # end of input
                        keys, pending = parse_keys(pending + data.decode(errors="replace"))
                        for k in keys:
                            last_key = time.monotonic()
                            k = k.lower()
                            if k == "w":
                                v = min(vmax, round(v + args.step_v, 3))
                            elif k == "s":
                                v = max(-vmax, round(v - args.step_v, 3))
                            elif k == "a":
                                w = min(wmax, round(w + args.step_w, 3))
                            elif k == "d":
                                w = max(-wmax, round(w - args.step_w, 3))
                            elif k in (" ", "x"):
                                v = w = 0.0
                            elif k == "e":
                                v = w = 0.0
                                robot.estop()
                            elif k == "c":
                                left = robot.clear()
                                out.write(f"cleared; still active: {', '.join(r.value for r in left) or 'none'}\n")
                            elif k == "q":
                                quit_now = True
                                break
                            robot.drive(v, w)
                    if quit_now:
                        break
                    if args.deadman and (v or w) and time.monotonic() - last_key > args.deadman:
                        v = w = 0.0
                        robot.drive(0.0, 0.0)
                        out.write("deadman: no key, stopping\n")
                    if robot.controller.requested == (0.0, 0.0) and (v or w):
                        v = w = 0.0  # the supervisor dropped the request (stop): show it
                    st = robot.status()
                    p = st.pose
                    pos = "-" if p is None else f"x {p.position[0]:+.2f} y {p.position[1]:+.2f} yaw {p.yaw:+.2f}"
                    c = st.command
                    line = (
                        f"req v {v:+.2f} w {w:+.2f}  cmd v {c.v if c else 0:+.2f} w {c.omega if c else 0:+.2f}  "
                        f"{pos}  link {'up' if st.link.connected else 'DOWN'}  safety {st.safety}"
                    )
                    if tty_out:
                        out.write("\r\x1b[K" + line[:200])
                    elif line != last_line:
                        out.write(line + "\n")
                    last_line = line
                    out.flush()
        finally:
            robot.stop()
            out.write("\nstopped\n")
            out.flush()
    return 0
