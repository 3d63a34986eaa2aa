"""Building the twins from a :class:`~.sim_config.SimConfig`: motors, slave boards, host firmware settings.

Why apart: this is the wiring harness — which motor sits on which slave channel, in which
direction, with which units and limits — and it is the same whether the simulation runs in
real time, faster, or is stepped by hand; :mod:`.simulation` only runs what this builds.
"""

from __future__ import annotations

import math
from dataclasses import replace

import can
import numpy as np

from .errors import SimError
from .faults import FaultSchedule
from .host_board import HostSettings
from .motor import MotorBank, flipper_motor, track_motor
from .sim_config import TRACK_MOTORS, SimConfig
from .slave_board import Channel, SlaveBoard, SlaveParams

__all__ = ["drivetrain", "host_settings", "slave_boards"]


def drivetrain(cfg: SimConfig) -> tuple[MotorBank, np.ndarray]:
    """The six motors and the sign of each one's wiring (-1: inverted), in spec order."""
    tpr = cfg.encoder_ticks_per_rev
    # Half the body's mass, reflected through the sprocket, is part of each track motor's inertia:
    # the vehicle's load torque includes m·a (from its lagged acceleration estimate), which fed
    # back explicitly to a motor ~6x lighter than the body is unstable; tick() takes it back out.
    body = 0.5 * cfg.mass * cfg.sprocket_radius**2
    params = [
        track_motor(
            gear_ratio=cfg.track_gear_ratio, ticks_per_rev=tpr, max_current=cfg.max_current[i], load_inertia=body
        )
        if TRACK_MOTORS[i]
        else flipper_motor(gear_ratio=cfg.flipper_gear_ratio, ticks_per_rev=tpr, max_current=cfg.max_current[i])
        for i in range(6)
    ]
    return MotorBank(params), np.array([-1.0 if inv else 1.0 for inv in cfg.motor_inverted])


def slave_boards(cfg: SimConfig, bank: MotorBank, bus: can.BusABC | None, faults: FaultSchedule) -> list[SlaveBoard]:
    """The slave twins on ``bus``, each driving its two motors of ``bank`` as ``cfg`` wires them."""
    sp = SlaveParams(
        track_kp=cfg.track_kp,
        track_ki=cfg.track_ki,
        track_kd=cfg.track_kd,
        flipper_kp=cfg.flipper_kp,
        flipper_ki=cfg.flipper_ki,
        flipper_kd=cfg.flipper_kd,
        slave_report_rate=cfg.slave_report_rate,
        max_flipper_speed=cfg.max_flipper_speed,
        max_track_speed=cfg.max_track_speed,
    )
    slaves = []
    for sid in cfg.slave_ids:
        chans = []
        for ch in (0, 1):
            idx = next((i for i in range(6) if cfg.motor_slave[i] == sid and cfg.motor_channel[i] == ch), None)
            if idx is None:
                continue
            if TRACK_MOTORS[idx]:
                unit = cfg.sprocket_radius / cfg.track_gear_ratio
                lo, hi = -math.inf, math.inf
            else:
                unit = 1.0 / cfg.flipper_gear_ratio
                # the arm's limits in the motor's own direction
                a, b = cfg.flipper_min_angle, cfg.flipper_max_angle
                lo, hi = (a, b) if not cfg.motor_inverted[idx] else (-b, -a)
            chans.append(
                Channel(
                    motor=idx,
                    kind="track" if TRACK_MOTORS[idx] else "flipper",
                    unit_per_rad=unit,
                    ticks_per_unit=cfg.encoder_ticks_per_rev / (2 * math.pi) / unit,
                    min_pos=lo,
                    max_pos=hi,
                )
            )
        if len(chans) != 2:
            raise SimError(f"simulation config: slave {sid} drives {len(chans)} motor(s); each slave drives two")
        slaves.append(
            SlaveBoard(
                sid,
                (chans[0], chans[1]),
                bank,
                bus,
                params=replace(sp),
                supply_voltage=cfg.supply_voltage,
                host_timeout=cfg.slave_host_timeout,
                status_rate=cfg.slave_status_rate,
                faults=faults,
            )
        )
    return slaves


def host_settings(cfg: SimConfig) -> HostSettings:
    """What the host twin's firmware is built with: parameters, wiring, limits, version."""
    return HostSettings(
        params=cfg.host_params(),
        motor_slave=cfg.motor_slave,
        motor_channel=cfg.motor_channel,
        motor_inverted=cfg.motor_inverted,
        motor_kind=tuple("track" if k else "flipper" for k in TRACK_MOTORS),
        slave_ids=cfg.slave_ids,
        flipper_min_angle=cfg.flipper_min_angle,
        flipper_max_angle=cfg.flipper_max_angle,
        firmware_version=cfg.firmware_version,
    )
