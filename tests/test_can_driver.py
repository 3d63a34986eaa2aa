"""CanDriver on a real python-can udp_multicast bus shared by two processes' worth of sockets."""

from __future__ import annotations

import os
import queue
import threading
import time

import can
import pytest
from tunnelbot.drivers.can_driver import CanDriver, parse_can_channel
from tunnelbot.drivers.errors import DeviceNotFoundError, DeviceTimeoutError, DriverError
from tunnelbot.firmware_protocol import codec
from tunnelbot.firmware_protocol import messages as m
from waiting import wait_for


def fresh_channel() -> str:
    a, b, c = os.urandom(3)
    return f"udp_multicast:239.{1 + a % 254}.{b}.{1 + c % 254}"


class SlavePeer:
    """A slave stand-in on its own bus object: answers SLAVE_PARAM_SET, sends encoders on demand."""

    def __init__(self, channel):
        self.bus = can.Bus(interface="udp_multicast", channel=channel.split(":", 1)[1], fd=False)
        CanDriver._isolate(self.bus)
        self.params = {int(m.ParamId.TRACK_KP): 2.0}
        self.counter = 0
        self.running = True
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def send(self, msg, slave_id=1, counter=None):
        msg = type(msg)(**{**{k: getattr(msg, k) for k in msg.__dataclass_fields__}, "counter": counter or 0})
        aid, data = codec.can_encode(msg, slave_id)
        self.bus.send(can.Message(arbitration_id=aid, data=data, is_extended_id=False))

    def run(self):
        while self.running:
            raw = self.bus.recv(0.05)
            if raw is None:
                continue
            try:
                sid, msg = codec.can_decode(raw.arbitration_id, bytes(raw.data))
            except Exception:
                continue
            if msg.NAME == "SLAVE_PARAM_SET" and sid in (1, 2):  # slave 3 is switched off
                ok = int(msg.param) in self.params
                if ok and not msg.get_only:
                    self.params[int(msg.param)] = msg.value
                self.counter += 1
                self.send(
                    m.SlaveParamValue(param=msg.param, value=self.params.get(int(msg.param), 0.0), ok=int(ok)),
                    sid,
                    self.counter & 0xFF,
                )

    def close(self):
        self.running = False
        self.thread.join(2)
        self.bus.shutdown()


@pytest.fixture
def bus_pair():
    ch = fresh_channel()
    peer = SlavePeer(ch)
    with CanDriver(ch) as drv:
        time.sleep(0.05)
        yield drv, peer
    peer.close()


def test_params_and_decoding(bus_pair):
    drv, peer = bus_pair
    assert drv.get_param(1, "track_kp") == pytest.approx(2.0)
    assert drv.set_param(1, "track_kp", 3.5) == pytest.approx(3.5)
    assert peer.params[int(m.ParamId.TRACK_KP)] == pytest.approx(3.5)
    with pytest.raises(DriverError, match="refused parameter track_ki"):
        drv.set_param(1, "track_ki", 1.0)
    with pytest.raises(DeviceTimeoutError, match="slave 3 did not answer"):
        drv.get_param(3, "track_kp", timeout=0.2)


def test_counter_gaps_counted_and_unknown_frames_kept(bus_pair):
    drv, peer = bus_pair
    undecoded: queue.Queue = queue.Queue()
    # listening before the frames go out: wait_for() after the send could miss a frame the
    # reader thread had already handled (it did once in CI)
    drv.add_listener(lambda f: undecoded.put(f) if f.msg is None else None)
    enc = m.SlaveEncoders(encoder=(100, -100), state=m.SlaveState.RUNNING)
    for c in (0, 1, 2, 5, 6):  # 3 and 4 lost on the "bus"
        peer.send(enc, 2, c)
    peer.bus.send(can.Message(arbitration_id=0x7F0, data=b"\x01\x02", is_extended_id=False))
    f = undecoded.get(timeout=2.0)
    assert "0x7f0" in f.error.lower()
    wait_for(lambda: drv.stats()["lost"] >= 2, 2.0, "the driver to count the two lost frames")
    s = drv.stats()
    assert s["lost"] == 2 and s["undecodable"] >= 1
    last = drv.last("SLAVE_ENCODERS", 2)
    assert last.msg.encoder == (100, -100) and last.slave_id == 2
    assert "SLAVE_ENCODERS" in str(last)


def test_send_targets_seen_by_peer(bus_pair):
    drv, _ = bus_pair
    seen = []
    listener = can.Bus(interface="udp_multicast", channel=drv.name, fd=False)
    CanDriver._isolate(listener)
    try:
        drv.send_targets(1, (0.25, -0.25))
        drv.send_targets(1, (0.3, -0.3))
        end = time.monotonic() + 2
        while len(seen) < 2 and time.monotonic() < end:
            raw = listener.recv(0.1)
            if raw is not None and raw.arbitration_id == 0x101:
                seen.append(codec.can_decode(raw.arbitration_id, bytes(raw.data))[1])
    finally:
        listener.shutdown()
    assert [s.target for s in seen] == [(0.25, -0.25), (0.3, -0.3)]
    assert [s.counter for s in seen] == [0, 1]


def test_bad_channels():
    with pytest.raises(DriverError, match="expected INTERFACE:CHANNEL"):
        parse_can_channel("can0")
    with pytest.raises(DeviceNotFoundError, match="socketcan:nosuchcan9: no network interface"):
        CanDriver("socketcan:nosuchcan9").open()
    with pytest.raises(DriverError, match=r"unknown python-can interface 'bogusiface'; expected one of .*socketcan"):
        CanDriver("bogusiface:x")  # refused before anything is opened (drivers/addresses.py)
    with pytest.raises(DriverError, match="slcan:/dev/nonexistent-tty: could not open"):
        CanDriver("slcan:/dev/nonexistent-tty").open()
