"""The host twin's CAN side: the slaves it expects, what they last reported, the frames it sends them.

Why apart from :mod:`.host_board`: the serial side (the PC's commands, telemetry, faults)
and the CAN side share only a little state — the encoder counts and currents the slaves
report, which slaves are alive — so the CAN side keeps that state and hands the board
:class:`Notice` s to report to the PC, in the order they happened.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import can

from ..firmware_protocol import codec
from ..firmware_protocol import messages as m
from ..firmware_protocol.errors import ProtocolError
from . import host_rules as rules

if TYPE_CHECKING:
    from .host_board import HostSettings

__all__ = ["Notice", "SlaveLink", "SlaveSide"]

F = m.FaultCode
S = m.Status


@dataclass
class SlaveLink:
    """What the host knows of one slave: when it was last heard, its state and faults, its last encoder counts."""

    slave_id: int
    seen: float | None = None
    ok: bool = False
    lost_reported: bool = False
    raw: list[int | None] = field(default_factory=lambda: [None, None])  # last 24-bit counts by channel
    state: int = int(m.SlaveState.BOOT)
    faults: int = 0
    spec_ok: bool = True


@dataclass(frozen=True)
class Notice:
    """Something the CAN side saw that the PC is told: a FAULT (code, source, detail) and/or a LOG line."""

    fault: tuple[m.FaultCode, int, int] | None = None
    log: tuple[m.LogLevel, str] | None = None
    lost: bool = False  # a slave fell silent: the motors must stop


class SlaveSide:
    """The host's CAN port and its view of the slaves, fresh at every boot.

    ``enc`` and ``current`` are per motor (spec order), in the motors' own direction, as the
    slaves measure them: encoder counts accumulated from their 24-bit reports (re-based on
    the first report after a boot), currents as last reported.
    """

    def __init__(self, settings: HostSettings, bus: can.BusABC | None, stats: dict[str, int]) -> None:
        self.settings = settings
        self.bus = bus
        self.stats = stats  # the board's counters: can_tx, can_rx, can_errors
        self.links = {sid: SlaveLink(sid) for sid in settings.slave_ids}
        self.target_counters = {sid: 0 for sid in settings.slave_ids}
        self.param_counters = {sid: 0 for sid in settings.slave_ids}
        self.rx_counters = codec.CounterTracker()
        self.enc = [0] * 6
        self.current = [0.0] * 6

    # -- sending -------------------------------------------------------------------------
    def send_targets(self, per_slave: dict[int, list]) -> None:
        """SLAVE_TARGETS to each slave, from :func:`.host_rules.slave_commands`."""
        for sid, (modes, targets) in per_slave.items():
            counter = self.target_counters[sid]
            self.target_counters[sid] = (counter + 1) & 0xFF
            self._send(m.SlaveTargets(mode=tuple(modes), target=tuple(targets), counter=counter), sid)

    def send_param(self, pid: int, value: float, sids: Iterable[int]) -> None:
        """SLAVE_PARAM_SET of one parameter to the slaves ``sids``."""
        for sid in sids:
            counter = self.param_counters[sid]
            self.param_counters[sid] = (counter + 1) & 0xFF
            self._send(m.SlaveParamSet(param=pid, value=value, get_only=0, counter=counter), sid)

    def _send(self, msg: object, sid: int) -> None:
        if self.bus is None:
            return
        aid, data = codec.can_encode(msg, sid)
        try:
            self.bus.send(can.Message(arbitration_id=aid, data=data, is_extended_id=False), timeout=0.01)
            self.stats["can_tx"] += 1
        except (can.CanError, OSError):
            self.stats["can_errors"] += 1

    # -- receiving -----------------------------------------------------------------------
    def receive(self, t: float, *, discard: bool = False) -> list[Notice]:
        """Handle every frame waiting on the bus (or drop them all: in reset, still booting)."""
        out: list[Notice] = []
        bus = self.bus
        if bus is None:
            return out
        while True:
            try:
                msg = bus.recv(0)
            except (can.CanError, OSError):
                self.stats["can_errors"] += 1
                return out
            if msg is None:
                return out
            if discard or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                continue
            base = msg.arbitration_id & ~0x7F
            if base in (0x100, 0x300):
                continue  # host-to-slave traffic (our own, echoed by the bus, or a user's)
            try:
                sid, decoded = codec.can_decode(msg.arbitration_id, bytes(msg.data))
            except ProtocolError:
                self.stats["can_errors"] += 1
                continue
            link = self.links.get(sid)
            if link is None:
                continue
            self.stats["can_rx"] += 1
            self.rx_counters.update(msg.arbitration_id, decoded.counter)
            self._on_slave(t, link, decoded, out)

    def _on_slave(self, t: float, link: SlaveLink, msg: object, out: list[Notice]) -> None:
        link.seen = t
        if not link.ok:
            link.ok = True
            if link.lost_reported:
                out.append(Notice(log=(m.LogLevel.INFO, f"slave {link.slave_id} is back")))
            link.lost_reported = False
        sid = link.slave_id
        if isinstance(msg, m.SlaveEncoders):
            for ch in (0, 1):
                idx = rules.motor_index(self.settings, sid, ch)
                raw = msg.encoder[ch]
                last = link.raw[ch]
                if idx is None:
                    continue
                if last is None:
                    self.enc[idx] = raw  # re-based on the slave's count after a (host) boot
                else:
                    delta = ((raw - last + (1 << 23)) & 0xFFFFFF) - (1 << 23)
                    self.enc[idx] += delta
                link.raw[ch] = raw
            self._slave_state(link, int(msg.state), out)
        elif isinstance(msg, m.SlaveCurrents):
            for ch in (0, 1):
                idx = rules.motor_index(self.settings, sid, ch)
                if idx is not None:
                    self.current[idx] = msg.current[ch]
        elif isinstance(msg, m.SlaveStatus):
            self._slave_state(link, int(msg.state), out)
            new = int(msg.faults) & ~link.faults
            link.faults = int(msg.faults)
            first = rules.motor_index(self.settings, sid, 0)
            first = -1 if first is None else first
            if new & m.SlaveFaults.OVERCURRENT:
                text = f"slave {sid}: motor at its current limit"
                out.append(Notice(fault=(F.OVERCURRENT, sid, first), log=(m.LogLevel.ERROR, text)))
            if new & m.SlaveFaults.ENCODER_FAULT:
                text = f"slave {sid}: a driven motor's encoder does not move"
                out.append(Notice(fault=(F.ENCODER_FAULT, sid, first), log=(m.LogLevel.ERROR, text)))
            if msg.spec_hash16 != (m.SPEC_HASH & 0xFFFF):
                if link.spec_ok:
                    text = f"slave {sid} built from another spec ({msg.spec_hash16:04x})"
                    fault = (F.SLAVE_SPEC_MISMATCH, sid, msg.spec_hash16)
                    out.append(Notice(fault=fault, log=(m.LogLevel.ERROR, text)))
                link.spec_ok = False
            else:
                link.spec_ok = True
        elif isinstance(msg, m.SlaveParamValue) and not msg.ok:
            text = f"slave {sid} refused parameter {m.ParamId(msg.param).name.lower()}"
            out.append(Notice(log=(m.LogLevel.WARNING, text)))

    @staticmethod
    def _slave_state(link: SlaveLink, state: int, out: list[Notice]) -> None:
        if state == m.SlaveState.BUS_OFF and link.state != m.SlaveState.BUS_OFF:
            text = f"slave {link.slave_id} recovered from CAN bus-off"
            out.append(Notice(fault=(F.CAN_BUS_OFF, link.slave_id, 0), log=(m.LogLevel.ERROR, text)))
        link.state = state

    # -- watching ------------------------------------------------------------------------
    def check_lost(self, t: float, booted: float) -> list[Notice]:
        """Slaves silent for longer than ``slave_timeout`` (since ``booted`` if never heard), each reported once."""
        out: list[Notice] = []
        timeout = self.settings.slave_timeout
        for link in self.links.values():
            ref = link.seen if link.seen is not None else booted
            if t - ref > timeout and not link.lost_reported:
                link.ok = False
                link.lost_reported = True
                text = f"slave {link.slave_id} silent for {t - ref:.2f} s: motors stopped"
                fault = (F.SLAVE_LOST, link.slave_id, round((t - ref) * 1000))
                out.append(Notice(fault=fault, log=(m.LogLevel.ERROR, text), lost=True))
        return out

    def status_bits(self) -> int:
        """TELEMETRY status bits of the CAN side: which slaves are alive, their overcurrent / encoder faults."""
        bits = 0
        for sid, flag in zip(self.settings.slave_ids[:3], (S.SLAVE1_OK, S.SLAVE2_OK, S.SLAVE3_OK), strict=False):
            if self.links[sid].ok:
                bits |= flag
        faults = 0
        for link in self.links.values():
            faults |= link.faults
        if faults & m.SlaveFaults.OVERCURRENT:
            bits |= S.OVERCURRENT
        if faults & m.SlaveFaults.ENCODER_FAULT:
            bits |= S.ENCODER_FAULT
        return bits
