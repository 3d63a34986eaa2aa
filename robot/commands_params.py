"""``tunnelbot params --robot ADDR [list | get NAME | set NAME VALUE]``: the host board's parameters."""

from __future__ import annotations

import argparse

from .arguments import number
from .robot_options import add_robot_options, config_from_args

#: Units of the parameters (from the spec's comments) for display, in the spec's ``ParamId``
#: order (a test holds the two together, so the ``get`` help below needs no protocol import).
UNITS = {
    "track_kp": "V/(m/s)",
    "track_ki": "V/m",
    "track_kd": "V/(m/s^2)",
    "flipper_kp": "V/rad",
    "flipper_ki": "V/(rad s)",
    "flipper_kd": "V/(rad/s)",
    "watchdog_timeout": "s",
    "telemetry_rate": "Hz",
    "range_stop_distance": "m",
    "max_track_speed": "m/s",
    "slave_report_rate": "Hz",
    "max_flipper_speed": "rad/s",
    "flipper_min_angle": "rad",
    "flipper_max_angle": "rad",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("params", help="list, read or set the host board's parameters")
    add_robot_options(p)
    psub = p.add_subparsers(dest="params_command", metavar="ACTION")
    lst = psub.add_parser("list", help="every parameter and its value (the default)")
    add_robot_options(lst, nested=True)
    lst.set_defaults(func=run)
    g = psub.add_parser("get", help="read one parameter")
    g.add_argument("name", metavar="NAME", help=", ".join(UNITS))
    add_robot_options(g, nested=True)
    g.set_defaults(func=run)
    s = psub.add_parser("set", help="set one parameter (SI units)")
    s.add_argument("name", metavar="NAME")
    s.add_argument("value", metavar="VALUE", type=number())
    add_robot_options(s, nested=True)
    s.set_defaults(func=run)
    p.set_defaults(func=run, params_command="list")


def _line(name: str, value: float) -> str:
    return f"{name:<20} {value:g} {UNITS.get(name, '')}".rstrip()


def run(args: argparse.Namespace) -> int:
    from ..drivers.host_board import HostBoard, param_id

    cfg = config_from_args(args)
    geo = cfg.geometry
    action = args.params_command or "list"
    pid = param_id(args.name) if action in ("get", "set") else None  # bad names fail before opening the port
    board = HostBoard(
        cfg.devices.host_serial,
        metres_per_tick=geo.metres_per_tick,
        radians_per_flipper_tick=geo.radians_per_flipper_tick,
        baudrate=cfg.devices.baudrate,
        heartbeat_period=cfg.limits.heartbeat_period,
        handshake_timeout=args.timeout,
    )
    with board:
        if action == "list":
            for name, value in board.list_params().items():
                print(_line(name, value))
        elif action == "get":
            print(_line(pid.name.lower(), board.get_param(pid)))
        else:
            print(_line(pid.name.lower(), board.set_param(pid, args.value)))
    return 0
