"""The generated C codec against Python, byte for byte, through the shared test vectors.

The generated source is compiled once per session with the machine's gcc
(``-Wall -Wextra -Werror -std=c99 -pedantic``) into ``tests/c/harness.c``, a line-command
program that fills structs from raw values, encodes, and feeds its byte-at-a-time decoder.
"""

from __future__ import annotations

import json
import random
import shutil
import struct
import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tunnelbot.firmware_protocol import codec, fault_injection, gen_vectors, generate
from tunnelbot.firmware_protocol import messages as m

ROOT = Path(__file__).resolve().parents[1]
GEN = ROOT / "firmware_protocol" / "generated"
HARNESS = ROOT / "tests" / "c" / "harness.c"
CFLAGS = ["-Wall", "-Wextra", "-Werror", "-std=c99", "-pedantic", "-O1"]
SERIAL = [c for c in m.MESSAGES if c.LINK == "serial"]
CAN = [c for c in m.MESSAGES if c.LINK == "can"]
END = ("F ", "C ", "CM ", "S ")


class Harness:
    """A running harness process; one request, one reply (the decoder's reply ends with its S line)."""

    def __init__(self, exe: Path) -> None:
        self.proc = subprocess.Popen([str(exe)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)

    def ask(self, command: str) -> list[str]:
        assert self.proc.stdin and self.proc.stdout
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        lines = []
        while True:
            line = self.proc.stdout.readline()
            assert line, f"harness exited (rc {self.proc.poll()}) on {command[:80]!r}"
            lines.append(line.rstrip("\n"))
            if line.startswith(END):
                return lines

    def close(self) -> None:
        if self.proc.stdin:
            self.proc.stdin.close()
        self.proc.wait(timeout=10)


@pytest.fixture(scope="session")
def harness_exe(tmp_path_factory) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("needs gcc to compile the generated C")
    out = tmp_path_factory.mktemp("c_codec") / "harness"
    cmd = [gcc, *CFLAGS, "-DTB_PROTOCOL_REFLECTION", f"-I{GEN}", str(GEN / "tunnelbot_protocol.c"), str(HARNESS)]
    result = subprocess.run([*cmd, "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return out


@pytest.fixture(scope="session")
def harness(harness_exe):
    h = Harness(harness_exe)
    yield h
    h.close()


@pytest.fixture(scope="session")
def vectors() -> dict:
    return json.loads((GEN / generate.VECTORS).read_text())


def test_generated_source_compiles_without_reflection(tmp_path) -> None:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("needs gcc")
    result = subprocess.run(
        [gcc, *CFLAGS, "-c", str(GEN / "tunnelbot_protocol.c"), "-o", str(tmp_path / "p.o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "malloc" not in (GEN / "tunnelbot_protocol.c").read_text()


def test_vectors_cover_every_message(vectors) -> None:
    assert vectors["spec_hash"] == f"{m.SPEC_HASH:08x}"
    assert {v["message"] for v in vectors["serial"]} == {c.NAME for c in SERIAL}
    assert {v["message"] for v in vectors["can"]} == {c.NAME for c in CAN}


def test_python_agrees_with_the_vectors(vectors) -> None:
    for v in vectors["serial"]:
        msg = gen_vectors.message_from_fields(v["message"], v["fields"])
        assert codec.encode_frame(msg, v["seq"]).hex() == v["frame"], v["message"]
        (d,) = codec.FrameDecoder().feed(bytes.fromhex(v["frame"]))
        assert d.msg == msg and d.seq == v["seq"]
        assert gen_vectors.payload_tokens(type(msg), codec.encode_payload(msg)) == v["raw"]
    for v in vectors["can"]:
        msg = gen_vectors.message_from_fields(v["message"], v["fields"])
        assert codec.can_encode(msg, v["slave_id"]) == (v["can_id"], bytes.fromhex(v["data"]))
        assert codec.can_decode(v["can_id"], bytes.fromhex(v["data"])) == (v["slave_id"], msg)


def test_c_encodes_every_vector_byte_for_byte(harness, vectors) -> None:
    for v in vectors["serial"]:
        (reply,) = harness.ask(f"E {v['msg_id']} {v['seq']} {' '.join(v['raw'])}")
        assert reply == f"F {v['frame']}", v["message"]
    for v in vectors["can"]:
        (reply,) = harness.ask(f"CE {v['base_id']} {v['slave_id']} {' '.join(v['raw'])}")
        assert reply == f"C {v['can_id']} {v['data']}", v["message"]


def test_c_decodes_every_vector(harness, vectors) -> None:
    stream = "".join(v["frame"] for v in vectors["serial"])
    lines = harness.ask(f"D {stream}")
    expected = [f"M {v['msg_id']} {v['seq']}" + "".join(f" {t}" for t in v["raw"]) for v in vectors["serial"]]
    assert lines[:-1] == expected
    stats = [int(x) for x in lines[-1].split()[1:]]
    assert stats[0] == len(expected) and sum(stats[1:8]) == 0
    for v in vectors["can"]:
        (reply,) = harness.ask(f"CD {v['can_id']} {v['data']}")
        assert reply == f"CM {v['base_id']} {v['slave_id']} {' '.join(v['raw'])}"


any_serial = st.sampled_from(SERIAL).flatmap(
    lambda cls: st.integers(0, 2**32).map(lambda s: fault_injection.random_message(random.Random(s), cls))
)


@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(msg=any_serial, seq=st.integers(0, 0xFFFF))
def test_c_and_python_agree_on_random_messages(harness, msg, seq) -> None:
    frame = codec.encode_frame(msg, seq)
    raw = gen_vectors.payload_tokens(type(msg), codec.encode_payload(msg))
    (reply,) = harness.ask(f"E {msg.MSG_ID} {seq} {' '.join(raw)}")
    assert reply == f"F {frame.hex()}"
    lines = harness.ask(f"D {frame.hex()}")
    assert lines[0] == f"M {msg.MSG_ID} {seq} {' '.join(raw)}".rstrip()


@settings(max_examples=100, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cls=st.sampled_from(CAN), seed=st.integers(0, 2**32), slave=st.sampled_from(m.SPEC.can.slave_ids))
def test_c_and_python_agree_on_random_can_frames(harness, cls, seed, slave) -> None:
    msg = fault_injection.random_message(random.Random(seed), cls)
    can_id, data = codec.can_encode(msg, slave)
    raw = gen_vectors.payload_tokens(cls, data)
    assert harness.ask(f"CE {cls.BASE_ID} {slave} {' '.join(raw)}") == [f"C {can_id} {data.hex()}"]
    assert harness.ask(f"CD {can_id} {data.hex()}") == [f"CM {cls.BASE_ID} {slave} {' '.join(raw)}"]


def test_c_refuses_values_outside_the_spec(harness) -> None:
    # MOTOR_TARGETS with track_velocity[0] raw 5001 (5.001 m/s), then a bad control mode
    assert harness.ask("E 16 0 1 1 5001 0 1 1 1 1 0 0 0 0") == ["F ERR"]
    assert harness.ask("E 16 0 1 3 0 0 1 1 1 1 0 0 0 0") == ["F ERR"]
    assert harness.ask("E 16 0 1 1 5000 -5000 1 1 1 1 3200 -3200 0 0")[0].startswith("F 00")
    # SLAVE_ENCODERS i24 overflow, SLAVE_STATUS undefined fault bit, unknown slave
    assert harness.ask("CE 384 1 8388608 0 1 0") == ["C ERR"]
    assert harness.ask("CE 640 1 1 16 0 0 0") == ["C ERR"]
    assert harness.ask("CE 256 9 1 1 0 0 0") == ["C ERR"]
    assert harness.ask("CD 257 01010000") == ["CM ERR"]  # wrong DLC


def test_c_decoder_counts_like_python(harness) -> None:
    """Valid CRC around a bad value / unknown id / wrong length, a foreign-spec frame, garbage."""
    import crc32c
    from cobs import cobs

    def framed(body: bytes, seed: int = m.SPEC_HASH) -> bytes:
        return b"\x00" + cobs.encode(body + crc32c.crc32c(body, seed).to_bytes(4, "little")) + b"\x00"

    hb = m.Heartbeat(sender_time=1, echo_time=2)
    stream = b"".join(
        [
            framed(struct.pack("<BHBB", 1, 0, 0x11, 1) + b"\x09"),  # bad value
            framed(struct.pack("<BHBB", 1, 1, 0x7E, 1) + b"\x01"),  # unknown id
            framed(struct.pack("<BHBB", 1, 2, 0x11, 2) + b"\x00\x00"),  # bad length
            codec.encode_frame(hb, 3, spec_hash=m.SPEC_HASH ^ 1),  # another spec: CRC error
            b"\x05\x01",  # COBS block cut short
            b"\x01" * 400,  # runaway frame
            codec.encode_frame(hb, 7),
        ]
    )
    py = codec.FrameDecoder()
    out = py.feed(stream)
    lines = harness.ask(f"D {stream.hex()}")
    assert len(out) == 1 and lines[0].startswith("M 2 7 ")
    s = py.stats
    c = [int(x) for x in lines[-1].split()[1:]]
    assert c == [
        s.frames,
        s.crc_errors,
        s.oversize,
        s.bad_length,
        s.unknown_id,
        s.bad_value,
        s.cobs_errors,
        s.bad_version,
        s.seq_gaps,
        s.lost_frames,
    ]


def test_c_decoder_survives_fault_injection_like_python(harness) -> None:
    rng = random.Random(5)
    sent, stream = [], bytearray()
    for i in range(2500):
        msg = fault_injection.random_message(rng, rng.choice(SERIAL))
        frame = codec.encode_frame(msg, i)
        if rng.random() < 0.5:
            stream += fault_injection.corrupt(rng, frame, rng.choice(fault_injection.KINDS))
        else:
            stream += frame
        sent.append(msg)
    py = codec.FrameDecoder().feed(bytes(stream))
    lines = harness.ask(f"D {bytes(stream).hex()}")
    expected = [
        f"M {d.msg.MSG_ID} {d.seq} " + " ".join(gen_vectors.payload_tokens(type(d.msg), codec.encode_payload(d.msg)))
        for d in py
    ]
    assert [x.rstrip() for x in lines[:-1]] == [x.rstrip() for x in expected]
    assert all(d.msg == sent[d.seq] for d in py)


_REASONS = {"unknown_id": 1, "bad_length": 2, "bad_version": 3, "bad_value": 4}  # tb_reject_t


def _good_crc_frame(body: bytes) -> bytes:
    """A frame around ``body`` with the CRC right (seed 0 for HELLO's id, as any sender would)."""
    import crc32c
    from cobs import cobs

    seed = 0 if body[3] == m.Hello.MSG_ID else m.SPEC_HASH
    return b"\x00" + cobs.encode(body + crc32c.crc32c(body, seed).to_bytes(4, "little")) + b"\x00"


def _good_crc_payloads(stream: bytes) -> list[bytes]:
    """The payload bytes of each frame of ``stream`` whose CRC is good, in order (what the C side dumps)."""
    import crc32c
    from cobs import cobs

    out = []
    for chunk in stream.split(b"\x00"):
        if not chunk:
            continue
        try:
            raw = cobs.decode(chunk)
        except cobs.DecodeError:
            continue
        body, crc = raw[:-4], int.from_bytes(raw[-4:], "little")
        seed = 0 if len(body) > 3 and body[3] == m.Hello.MSG_ID else m.SPEC_HASH
        if len(body) >= 5 and crc32c.crc32c(body, seed) == crc:
            out.append(body[5:])
    return out


def _python_lines(stream: bytes) -> list[str]:
    out = []
    payloads = iter(_good_crc_payloads(stream))
    for d in codec.FrameDecoder(rejects=True).feed(stream):
        payload = next(payloads)
        if isinstance(d, codec.Rejected):
            out.append(f"R {d.msg_id} {d.seq} {_REASONS[d.reason]}")
        else:
            # the bytes as received: a string of invalid UTF-8 decodes with replacement characters
            # (protocol.md), which would not encode back to the same bytes
            raw = gen_vectors.payload_tokens(type(d.msg), payload[: codec.wire(type(d.msg)).size])
            out.append(f"M {d.msg.MSG_ID} {d.seq} {' '.join(raw)}".rstrip())
    return out


def test_c_decoder_reports_refused_frames_with_their_seq_and_id_like_python(harness) -> None:
    """The board's C decoder says which good-CRC frames it refused and why, so the firmware can NACK them."""
    hb = m.Heartbeat(sender_time=1, echo_time=2)
    stream = b"".join(
        [
            _good_crc_frame(struct.pack("<BHBB", 1, 10, 0x11, 1) + b"\x09"),  # ESTOP, undefined source
            _good_crc_frame(struct.pack("<BHBB", 1, 11, 0x7E, 1) + b"\x01"),  # unknown id
            _good_crc_frame(struct.pack("<BHBB", 1, 12, 0x31, 1) + b"\x07"),  # GET_PARAM one byte short
            _good_crc_frame(struct.pack("<BHBB", 2, 13, 0x12, 0)),  # CLEAR_ESTOP of protocol version 2
            _good_crc_frame(struct.pack("<BHBB", 1, 14, 0x31, 2) + b"\x63\x00"),  # GET_PARAM of param 99
            codec.encode_frame(hb, 15, spec_hash=m.SPEC_HASH ^ 1),  # another spec: a CRC error, nothing to answer
            codec.encode_frame(hb, 16),
        ]
    )
    lines = harness.ask(f"DR {stream.hex()}")
    assert lines[:-1] == _python_lines(stream)
    assert lines[:5] == ["R 17 10 4", "R 126 11 1", "R 49 12 2", "R 18 13 3", "R 49 14 4"]
    assert len(lines) == 7 and lines[5].startswith("M 2 16 ")
    (r,) = [d for d in codec.FrameDecoder(rejects=True).feed(stream) if isinstance(d, codec.Rejected)][4:]
    assert r.field == "param" and "99 is not a ParamId" in r.detail


any_body = st.tuples(
    st.sampled_from([1, 1, 1, 1, 0, 2]),  # header version, mostly right
    st.integers(0, 0xFFFF),
    st.sampled_from([c.MSG_ID for c in SERIAL] + [0x00, 0x7E, 0xFF]),
    st.binary(max_size=60),
    st.booleans(),  # len byte honest or not
)


@settings(max_examples=200, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(bodies=st.lists(any_body, min_size=1, max_size=6))
def test_c_and_python_agree_on_every_good_crc_frame_accepted_or_refused(harness, bodies) -> None:
    stream = b""
    for ver, seq, mid, payload, honest in bodies:
        cls = m.MESSAGES_BY_ID.get(mid)
        if cls is not None and honest and len(payload) >= codec.wire(cls).size:
            payload = payload[: codec.wire(cls).size]  # mostly the right size: many decode or fail on a value
        length = len(payload) if honest else (len(payload) + 1) & 0xFF
        stream += _good_crc_frame(struct.pack("<BHBB", ver, seq, mid, length) + payload)
    lines = harness.ask(f"DR {stream.hex()}")
    assert [x.rstrip() for x in lines[:-1]] == _python_lines(stream)
