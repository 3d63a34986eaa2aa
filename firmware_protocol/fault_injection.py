"""Fault injection for the serial framing: corrupt a stream, check the decoder's promises.

The promises (issue: fault injection): feeding a stream where frames were hit by bit
flips, dropped bytes, inserted bytes, truncation and random garbage never raises, never
yields a message that was not sent intact, and yields *every* intact frame, including
the one right after a corrupted frame (resync costs at most the corrupted frame).
Shared by the test suite (small runs) and ``bench/protocol.py`` (10^6 corrupted frames).
"""

from __future__ import annotations

import random
from collections import Counter
from dataclasses import dataclass, field

from . import codec
from . import messages as m
from . import spec as specmod

__all__ = ["KINDS", "FaultReport", "corrupt", "random_message", "run_fault_injection"]

KINDS = ("bit_flip", "drop_byte", "insert_byte", "truncate", "garbage")


def random_message(rng: random.Random, cls: type, ms: m.MessageSet | None = None) -> object:
    """A valid message of ``cls`` with random in-range values (raw values drawn on the wire grid)."""
    ms = ms or m.DEFAULT
    kwargs = {}
    for f in cls.SPEC.fields:
        ft = f.ftype
        n = ft.count if ft.is_array else 1

        def one(f: specmod.FieldSpec = f, ft: specmod.FieldType = ft) -> object:
            if ft.is_str:
                size = rng.randint(0, ft.count)
                return "".join(rng.choice("abcdefghijklmnopqrstuvwxyz0123456789 .-") for _ in range(size))
            if ft.is_float:
                return codec.round_f32(rng.uniform(-1e6, 1e6))
            if f.enum:
                return rng.choice(list(ms.enums[f.enum]))
            if f.flags:
                return ms.flags[f.flags](rng.getrandbits(64) & ms.spec.flags[f.flags].mask)
            lo, hi = f.raw_bounds
            raw = rng.randint(lo, hi)
            return codec.raw_to_value(f, raw)

        values = [one() for _ in range(n)]
        kwargs[f.name] = tuple(values) if ft.is_array else values[0]
    return cls(**kwargs)


def corrupt(rng: random.Random, frame: bytes, kind: str) -> bytes:
    """``frame`` damaged one way (the result may be empty)."""
    data = bytearray(frame)
    if kind == "bit_flip":
        for _ in range(rng.choice((1, 1, 2, 3, 8))):
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
    elif kind == "drop_byte":
        for _ in range(rng.choice((1, 1, 2, 5))):
            if data:
                del data[rng.randrange(len(data))]
    elif kind == "insert_byte":
        for _ in range(rng.choice((1, 1, 2, 5))):
            data.insert(rng.randrange(len(data) + 1), rng.randrange(256))
    elif kind == "truncate":
        data = data[: rng.randrange(len(data))]
    elif kind == "garbage":
        garbage = rng.randbytes(rng.randint(1, 300))
        data = bytearray(garbage) if rng.random() < 0.5 else data[: rng.randrange(len(data))] + garbage
    else:
        raise ValueError(f"unknown fault kind {kind!r}; expected one of {KINDS}")
    if bytes(data) == frame:  # a flip pair that cancelled: force a real change
        data.append(0x55)
    return bytes(data)


@dataclass
class FaultReport:
    """What a fault-injection run did and what the decoder made of it."""

    frames: int = 0
    corrupted: int = 0
    good: int = 0
    by_kind: Counter = field(default_factory=Counter)
    decoded: int = 0
    exceptions: int = 0
    corrupted_accepted: int = 0  # decoded messages that were not an intact frame, in order
    good_missed: int = 0  # intact frames not decoded
    recovered: int = 0  # damaged frames whose message survived intact (e.g. only a delimiter was hit)
    good_after_corrupted: int = 0
    good_after_corrupted_decoded: int = 0
    stats: codec.DecoderStats | None = None

    @property
    def ok(self) -> bool:
        return (
            self.exceptions == 0
            and self.corrupted_accepted == 0
            and self.good_missed == 0
            and self.good_after_corrupted == self.good_after_corrupted_decoded
        )


def run_fault_injection(
    n_frames: int,
    *,
    seed: int = 0,
    p_corrupt: float = 0.5,
    chunk: int = 64,
    pool: int = 256,
) -> FaultReport:
    """Encode ``n_frames`` frames, corrupt a fraction, feed in ``chunk``-byte reads, compare."""
    rng = random.Random(seed)
    kinds_serial = [c for c in m.DEFAULT.messages if c.LINK == "serial"]
    weights = [8 if c.NAME in ("TELEMETRY", "MOTOR_TARGETS") else 1 for c in kinds_serial]
    messages = [random_message(rng, cls) for cls in rng.choices(kinds_serial, weights, k=pool)]
    report = FaultReport()
    decoder = codec.FrameDecoder()
    expected: list[tuple[int, object, bool, bool]] = []  # (seq, msg, intact, follows_a_corrupted_frame) per frame
    got: list[codec.Decoded] = []
    pending = bytearray()
    previous_corrupted = False
    block = 4096
    for i in range(n_frames):
        msg = messages[rng.randrange(pool)]
        seq = i & 0xFFFF
        frame = codec.encode_frame(msg, seq)
        report.frames += 1
        if rng.random() < p_corrupt:
            kind = rng.choice(KINDS)
            report.by_kind[kind] += 1
            report.corrupted += 1
            pending += corrupt(rng, frame, kind)
            expected.append((seq, msg, False, previous_corrupted))
            previous_corrupted = True
        else:
            report.good += 1
            expected.append((seq, msg, True, previous_corrupted))
            if previous_corrupted:
                report.good_after_corrupted += 1
            previous_corrupted = False
            pending += frame
        if len(pending) >= block or i == n_frames - 1:
            data = bytes(pending)
            pending.clear()
            for k in range(0, len(data), chunk):
                try:
                    got.extend(decoder.feed(data[k : k + chunk]))
                except Exception:
                    report.exceptions += 1
            _compare(report, expected, got)
    report.stats = decoder.stats
    return report


def _compare(report: FaultReport, expected: list, got: list) -> None:
    """Match decoded frames against the frames sent, in order, then clear both.

    Called at frame boundaries: every intact frame fed so far has been terminated, so
    each must have been decoded by now; a decoded message that is not exactly a sent (seq, message)
    is a corrupted message accepted.
    """
    j = 0
    for d in got:
        k = j
        while k < len(expected) and not (expected[k][0] == d.seq and expected[k][1] == d.msg):
            k += 1
        if k == len(expected):
            report.corrupted_accepted += 1
            continue
        report.good_missed += sum(1 for e in expected[j:k] if e[2])
        if expected[k][2]:
            report.decoded += 1
            if expected[k][3]:
                report.good_after_corrupted_decoded += 1
        else:
            report.recovered += 1
        j = k + 1
    report.good_missed += sum(1 for e in expected[j:] if e[2])
    # damaged frames after the last intact one may still sit unterminated in the decoder
    # (a lost delimiter): keep them so their intact survivors match in the next round
    last_intact = max((i for i, e in enumerate(expected) if e[2]), default=-1)
    del expected[: max(j, last_intact + 1)]
    got.clear()
