"""SerialLink over a real pty against a minimal protocol peer (the full twins are in test_hil_*).

The peer speaks the wire protocol with the real codec on the master side of a pty (the
twins' PtyPort: paced like a 1 Mbaud line, with hang-up and replug); it is a board stand-in
small enough to make each link behaviour (retries, NACK, resets) happen on demand.
"""

from __future__ import annotations

import os
import pty
import threading
import time

import pytest
from tunnelbot.drivers.errors import CommandRejectedError, DeviceNotFoundError, DeviceTimeoutError, DriverError
from tunnelbot.drivers.serial_link import SerialLink
from tunnelbot.firmware_protocol import codec
from tunnelbot.firmware_protocol import messages as m
from tunnelbot.firmware_protocol.errors import SpecMismatchError
from tunnelbot.hil_mocks.pty_port import PtyPort
from waiting import wait_for


class Peer:
    """A tiny board: HELLO, heartbeat echo, ACK (or NACK / silence on demand), telemetry."""

    def __init__(self, *, spec_hash=m.SPEC_HASH, telemetry_hz=100.0):
        self.port = PtyPort(baudrate=1_000_000)
        self.spec_hash = spec_hash
        self.telemetry_hz = telemetry_hz
        self.dec = codec.FrameDecoder()
        self.seq = 0
        self.t0 = time.monotonic()
        self.ignore_next = 0  # commands to swallow without an answer
        self.nack_next = False
        self.silent = False  # no HELLO answers at all
        self.received: list = []
        self.last_pc_hb = 0
        self.running = True
        self.thread = threading.Thread(target=self.run, daemon=True)

    def __enter__(self):
        self.port.open()
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.running = False
        self.thread.join(2)
        self.port.close()

    @property
    def path(self):
        return self.port.path

    def send(self, msg):
        self.port.write(codec.encode_frame(msg, self.seq, spec_hash=self.spec_hash))
        self.seq = (self.seq + 1) & 0xFFFF

    def hello(self):
        self.send(
            m.Hello(
                protocol_version=m.PROTOCOL_VERSION,
                spec_hash=self.spec_hash,
                board_kind=m.BoardKind.SIMULATOR,
                board_id=0,
                firmware_version="peer-1.0",
                uptime=round(time.monotonic() - self.t0, 3),
            )
        )

    def reset(self):
        """Reboot: uptime and sequence numbers restart, a HELLO announces it."""
        self.t0 = time.monotonic()
        self.seq = 0
        self.hello()

    def run(self):
        next_tel = time.monotonic()
        n = 0
        while self.running:
            for _, data in self.port.read():
                if self.spec_hash != m.SPEC_HASH:
                    self.dec.spec_hash = self.spec_hash
                for d in self.dec.feed(data):
                    self.handle(d)
            now = time.monotonic()
            if self.telemetry_hz and now >= next_tel and self.port.plugged:
                next_tel = now + 1 / self.telemetry_hz
                n += 1
                self.send(
                    m.Telemetry(
                        board_time=int((now - self.t0) * 1e6),
                        encoder=(n, -n, 0, 0, 0, 0),
                        current=(0.0,) * 6,
                        pitch=0.0,
                        roll=0.0,
                        range=3.0,
                        status=m.Status.TILT_VALID | m.Status.RANGE_VALID,
                    )
                )
            time.sleep(0.0005)

    def handle(self, d):
        msg = d.msg
        self.received.append(msg)
        if msg.NAME == "HELLO":
            if not self.silent:
                self.hello()
        elif msg.NAME == "HEARTBEAT":
            self.last_pc_hb = msg.sender_time
            self.send(m.Heartbeat(sender_time=int((time.monotonic() - self.t0) * 1e6), echo_time=msg.sender_time))
        elif msg.NAME in ("MOTOR_TARGETS", "ESTOP", "CLEAR_ESTOP", "SET_PARAM", "GET_PARAM"):
            if self.ignore_next:
                self.ignore_next -= 1
                return
            if self.nack_next:
                code = m.NackCode.ESTOPPED if self.nack_next is True else self.nack_next
                self.nack_next = False
                self.send(m.Nack(acked_id=msg.MSG_ID, acked_seq=d.seq, code=code))
                return
            if msg.NAME in ("SET_PARAM", "GET_PARAM"):
                self.send(m.ParamValue(param=msg.param, value=getattr(msg, "value", 0.25)))
            self.send(m.Ack(acked_id=msg.MSG_ID, acked_seq=d.seq))


def targets():
    return m.MotorTargets(
        track_mode=(m.ControlMode.VELOCITY,) * 2,
        track_velocity=(0.1, 0.1),
        flipper_mode=(m.ControlMode.VELOCITY,) * 4,
        flipper_target=(0.0,) * 4,
    )


def test_handshake_ack_heartbeat_and_telemetry():
    with Peer() as peer, SerialLink(peer.path) as link:
        got = []
        link.add_listener(lambda msg, seq, rx: got.append((msg, seq, rx)))
        assert link.hello.firmware_version == "peer-1.0"
        ack = link.command(targets())
        assert ack.NAME == "ACK" and ack.acked_id == m.MotorTargets.MSG_ID
        wait_for(lambda: len([g for g in got if g[0].NAME == "TELEMETRY"]) >= 20, 3.0, "20 TELEMETRY frames")
        wait_for(lambda: link.stats().rtt_median is not None, 3.0, "a heartbeat round-trip time")
        s = link.stats()
        assert s.acks >= 1 and s.ack_median is not None and s.ack_median < 1.0
        assert s.crc_errors == 0 and s.lost_frames == 0 and s.connected
        assert any(isinstance(x, m.Heartbeat) for x in peer.received)
        rx_times = [g[2] for g in got]
        assert rx_times == sorted(rx_times)


def test_retry_then_timeout():
    with Peer() as peer, SerialLink(peer.path, ack_timeout=0.05, retries=2) as link:
        peer.ignore_next = 1
        link.command(targets())
        assert link.stats().retries == 1
        peer.ignore_next = 10
        with pytest.raises(DeviceTimeoutError, match=r"no answer to MOTOR_TARGETS after 3 tries"):
            link.command(targets())
        assert link.stats().timeouts == 1


def test_nack_names_reason():
    with Peer() as peer, SerialLink(peer.path) as link:
        peer.nack_next = True
        with pytest.raises(CommandRejectedError, match="refused MOTOR_TARGETS: estopped") as e:
            link.command(targets())
        assert e.value.code == m.NackCode.ESTOPPED


def test_param_reply_predicate():
    with Peer() as peer, SerialLink(peer.path) as link:
        reply = link.command(
            m.SetParam(param=m.ParamId.TRACK_KP, value=1.5),
            reply=lambda msg: msg.NAME == "PARAM_VALUE" and msg.param == m.ParamId.TRACK_KP,
        )
        assert reply.value == pytest.approx(1.5)


def test_spec_mismatch_refused_with_both_hashes():
    with Peer(spec_hash=0x1234ABCD) as peer:
        with pytest.raises(SpecMismatchError) as e:
            SerialLink(peer.path).open()
        text = str(e.value)
        assert peer.path in text and "1234abcd" in text and f"{m.SPEC_HASH:08x}" in text


def test_silent_port_times_out_naming_address():
    master, slave = pty.openpty()
    try:
        path = os.ttyname(slave)
        with pytest.raises(DeviceTimeoutError, match=f"{path}: no HELLO from the host board within 0.3 s"):
            SerialLink(path, handshake_timeout=0.3).open()
    finally:
        os.close(slave)
        os.close(master)


def test_no_such_port():
    with pytest.raises(DeviceNotFoundError, match="/dev/does-not-exist: no such serial port"):
        SerialLink("/dev/does-not-exist").open()


def test_not_a_tty_and_bad_url(tmp_path):
    f = tmp_path / "plain-file"
    f.write_text("x")
    with pytest.raises(DriverError, match="plain-file: not a serial port"):
        SerialLink(str(f)).open()
    with pytest.raises(DriverError, match="nope://x: not a usable serial address"):
        SerialLink("nope://x").open()


def test_unplug_replug_and_board_reset_recover():
    with Peer() as peer, SerialLink(peer.path, handshake_timeout=0.5) as link:
        events = []
        link.add_state_listener(events.append)
        link.command(targets())
        peer.port.hangup(duration=0.4)
        wait_for(lambda: any(e.kind == "lost" for e in events), 3.0, "the link to report the hang-up")
        assert not link.connected
        wait_for(lambda: link.connected, 5.0, "the link to reconnect after the replug")
        assert link.stats().reconnects == 1
        link.command(targets())  # works again, same object
        peer.reset()
        wait_for(lambda: any(e.kind == "reset" for e in events), 3.0, "the link to report the board reset")
        assert link.stats().board_resets == 1
        link.command(targets())
        kinds = [e.kind for e in events]
        assert kinds.index("lost") < kinds.index("connected") < kinds.index("reset")


def test_the_pc_says_hello_again_to_a_board_that_rebooted_or_asks_for_one():
    """The board refuses motion without the PC's HELLO since its boot: its boot HELLO (seq 0) and a NACK
    no_hello both get one at once, and its answers (seq > 0) do not, so the two never ping-pong."""
    with Peer() as peer, SerialLink(peer.path) as link:
        assert link.hello.board_kind == m.BoardKind.SIMULATOR
        pc_hellos = [x for x in peer.received if x.NAME == "HELLO"]
        assert pc_hellos and all(h.board_kind == m.BoardKind.PC for h in pc_hellos)
        n = len(pc_hellos)
        peer.reset()  # a boot HELLO, seq 0
        wait_for(
            lambda: sum(1 for x in peer.received if x.NAME == "HELLO") == n + 1, 3.0, "a PC HELLO after the boot HELLO"
        )
        peer.nack_next = m.NackCode.NO_HELLO
        with pytest.raises(CommandRejectedError, match="no_hello"):
            link.command(targets())
        wait_for(
            lambda: sum(1 for x in peer.received if x.NAME == "HELLO") == n + 2, 3.0, "a PC HELLO after NACK no_hello"
        )
        time.sleep(0.2)  # a quiet window, not a wait: nothing may happen in it
        assert sum(1 for x in peer.received if x.NAME == "HELLO") == n + 2  # the answers start nothing
        link.command(targets())


def test_heartbeats_can_be_paused():
    with Peer() as peer, SerialLink(peer.path, heartbeat_period=0.01) as link:
        wait_for(lambda: peer.last_pc_hb != 0, 3.0, "the first PC heartbeat")
        link.heartbeats_enabled = False
        time.sleep(0.1)  # a beat already written reaches the peer
        n = sum(1 for x in peer.received if x.NAME == "HEARTBEAT")
        time.sleep(0.15)  # a quiet window, not a wait: no beat may come in it
        assert sum(1 for x in peer.received if x.NAME == "HEARTBEAT") == n


def test_a_stalled_heartbeat_is_measured_and_a_pause_is_not():
    """The board stops the robot when heartbeats stop; the link says how long the PC itself went quiet.
    (The Python heartbeat thread, the fallback; tests/test_heartbeat_native.py has the native one's.)"""
    with Peer() as peer, SerialLink(peer.path, heartbeat_period=0.01, native_heartbeat=False) as link:
        wait_for(lambda: peer.last_pc_hb != 0, 3.0, "the first PC heartbeat")
        link.heartbeats_enabled = False  # paused on purpose (the watchdog tests do this): not a stall
        time.sleep(0.3)
        link.heartbeats_enabled = True
        n = sum(1 for x in peer.received if x.NAME == "HEARTBEAT")
        wait_for(lambda: sum(1 for x in peer.received if x.NAME == "HEARTBEAT") >= n + 3, 3.0, "heartbeats to resume")
        s = link.stats()
        assert s.heartbeat_gap_max is not None and s.heartbeat_gap_max < 0.25
        with link._write_lock:  # the heartbeat thread cannot write: what a busy PC does to it
            time.sleep(0.3)
        wait_for(
            lambda: (link.stats().heartbeat_gap_max or 0) >= 0.3, 3.0, "the link to measure the 0.3 s heartbeat gap"
        )
        s = link.stats()
        assert s.heartbeats_late >= 1 and "heartbeat gap max" in s.summary()
