"""The serial link's counters as one frozen snapshot (:class:`LinkStats`).

What the robot, the recorder and the benches read of the link; the link fills it in
(``SerialLink.stats``).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["LinkStats", "percentile"]


@dataclass(frozen=True, kw_only=True)
class LinkStats:
    """A snapshot of the link's counters (times in seconds)."""

    address: str
    connected: bool
    frames_rx: int
    frames_tx: int
    bytes_rx: int
    bytes_tx: int
    crc_errors: int
    dropped: int  # every rejected frame: CRC, COBS, length, unknown id, bad value, version
    seq_gaps: int
    lost_frames: int  # frames missing by sequence number
    reconnects: int
    board_resets: int
    acks: int
    nacks: int
    retries: int
    timeouts: int
    heartbeats_rx: int
    heartbeat_gap_max: float | None  # longest time between two heartbeats sent (s): the PC's own stalls
    heartbeats_late: int  # sent more than HEARTBEAT_LATE_PERIODS after the previous one
    heartbeat_thread: str = "python"  # "native" (GIL-free) or "python" (the fallback)
    heartbeat_realtime: bool = False  # the native thread runs SCHED_FIFO (the scheduler cannot hold it up either)
    reader_realtime: bool = False  # the reader thread runs SCHED_FIFO (drivers/realtime.py)
    heartbeats_starved: int = 0  # times the heartbeats stopped because Python did not feed them for feed_timeout
    rtt_last: float | None  # heartbeat echo age: round trip + up to one PC heartbeat period of waiting
    rtt_median: float | None
    ack_median: float | None  # command write -> ACK receive
    ack_p99: float | None

    def summary(self) -> str:
        def ms(x: float | None) -> str:
            return "-" if x is None else f"{x * 1e3:.2f} ms"

        hb = self.heartbeat_thread + (", realtime" if self.heartbeat_realtime else "")
        return (
            f"{'up' if self.connected else 'DOWN'} rx {self.frames_rx} tx {self.frames_tx} "
            f"crc {self.crc_errors} dropped {self.dropped} gaps {self.seq_gaps} lost {self.lost_frames} "
            f"reconnects {self.reconnects} resets {self.board_resets} retries {self.retries} "
            f"timeouts {self.timeouts} rtt {ms(self.rtt_median)} ack {ms(self.ack_median)}/p99 {ms(self.ack_p99)} "
            f"heartbeat gap max {ms(self.heartbeat_gap_max)} late {self.heartbeats_late} "
            f"starved {self.heartbeats_starved} ({hb})"
        )


def percentile(values: list[float], q: float) -> float | None:
    """The ``q`` quantile (0..1) of ``values`` by nearest rank, None when there are none."""
    if not values:
        return None
    s = sorted(values)
    k = min(len(s) - 1, max(0, round(q * (len(s) - 1))))
    return s[k]
