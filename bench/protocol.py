"""Protocol throughput beside pymavlink, link capacity, and the full fault-injection run.

    .venv/bin/python bench/protocol.py [--frames N] [--repeats R] [--fault-frames N]

Everything runs on one core in this process. Encode = build the message object and frame
it (both libraries); decode = feed the byte stream in 64-byte chunks, as a serial read
delivers it, and get typed message objects back. pymavlink parses MAVLink 2 GPS_RAW_INT
(52-byte payload, like TELEMETRY's 52) with ``parse_buffer`` on the same chunking. Medians
of R repeats are printed (the machine is shared; ratios from the same run are what count:
the repeats of the two libraries are interleaved, and each ratio is the median of the
per-repeat ratios, so a burst of load elsewhere hits both sides of one ratio alike).
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time

from tunnelbot.firmware_protocol import codec, fault_injection
from tunnelbot.firmware_protocol import messages as m

CHUNK = 64


def chunks(stream: bytes, size: int = CHUNK) -> list[bytes]:
    return [stream[i : i + size] for i in range(0, len(stream), size)]


def interleaved(fns: list, repeats: int) -> list[list[float]]:
    """Seconds per run of each of ``fns``, run in turn ``repeats`` times (one list per fn)."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, t in zip(fns, times, strict=True):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
    return times


def paired_ratio(slow: list[float], fast: list[float]) -> float:
    """Median over repeats of slow/fast, each pair measured back to back."""
    return statistics.median(a / b for a, b in zip(slow, fast, strict=True))


def ours(cls: type, n: int) -> tuple:
    rng = random.Random(1)
    template = fault_injection.random_message(rng, cls)
    kwargs = {f.name: getattr(template, f.name) for f in cls.SPEC.fields}
    encode_frame = codec.encode_frame

    def encode() -> None:
        for i in range(n):
            encode_frame(cls(**kwargs), i & 0xFFFF)

    frames = [encode_frame(fault_injection.random_message(rng, cls), i & 0xFFFF) for i in range(n)]
    pieces = chunks(b"".join(frames))

    def decode() -> None:
        decoder = codec.FrameDecoder()
        got = 0
        for piece in pieces:
            got += len(decoder.feed(piece))
        assert got == n, (got, n)

    return encode, decode, len(frames[0])


def mavlink(n: int) -> tuple | None:
    try:
        from pymavlink.dialects.v20 import common as mav
    except ImportError:
        return None
    sender = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    args = (123456789, 3, 473977418, 85455950, 500000, 120, 150, 1500, 9000, 12, 500000, 2000, 3000, 4000, 50)

    def encode() -> None:
        for _ in range(n):
            sender.gps_raw_int_encode(*args).pack(sender)

    stream = b"".join(sender.gps_raw_int_encode(*args).pack(sender) for _ in range(n))
    pieces = chunks(stream)

    def decode() -> None:
        parser = mav.MAVLink(None)
        got = 0
        for piece in pieces:
            out = parser.parse_buffer(piece)
            if out:
                got += len(out)
        assert got == n, (got, n)

    frame_len = len(stream) // n
    return encode, decode, frame_len


def can_frame_bits(dlc: int) -> int:
    """Worst-case bits of a classic CAN 2.0A data frame incl. bit stuffing and 3-bit interframe space."""
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000, help="frames per throughput run")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--fault-frames", type=int, default=2_010_000, help="frames in the fault run (half corrupted)")
    args = parser.parse_args(argv)

    print(f"# tunnelbot protocol bench (spec {m.SPEC_HASH:08x}, Python {sys.version.split()[0]}, one core)")
    print(f"# {args.frames} frames per run, median of {args.repeats}, decode fed in {CHUNK}-byte chunks\n")
    n = args.frames
    sides = [ours(m.Telemetry, n), ours(m.MotorTargets, n)]
    names = [("tunnelbot TELEMETRY", 52), ("tunnelbot MOTOR_TARGETS", 18)]
    peer = mavlink(n)
    if peer:
        sides.append(peer)
        names.append(("pymavlink GPS_RAW_INT (MAVLink 2)", 52))
    enc_t = interleaved([s[0] for s in sides], args.repeats)
    dec_t = interleaved([s[1] for s in sides], args.repeats)
    rows = []
    for (name, payload), side, et, dt in zip(names, sides, enc_t, dec_t, strict=True):
        rows.append((name, payload, statistics.median(et) / n, statistics.median(dt) / n, side[2]))
    tel = rows[0][2:]
    mav = rows[2][2:] if peer else None
    print(
        f"| {'codec / message':34} | payload B | frame B | encode frames/s | encode µs | decode frames/s | decode µs |"
    )
    print(f"| {'-' * 34} | --- | --- | --- | --- | --- | --- |")
    for name, payload, enc, dec, frame_len in rows:
        print(
            f"| {name:34} | {payload:9} | {frame_len:7} | {1 / enc:15,.0f} | {enc * 1e6:9.2f} | "
            f"{1 / dec:15,.0f} | {dec * 1e6:9.2f} |"
        )
    if mav:
        dec_ratios = [a / b for a, b in zip(dec_t[2], dec_t[0], strict=True)]
        print(
            f"\nTELEMETRY decode / pymavlink parse_buffer: {paired_ratio(dec_t[2], dec_t[0]):.2f}x (target >= 4x; "
            f"per repeat {min(dec_ratios):.2f}..{max(dec_ratios):.2f})"
        )
        print(f"TELEMETRY encode / pymavlink encode:       {paired_ratio(enc_t[2], enc_t[0]):.2f}x")

    # ---- link capacity
    spec = m.SPEC
    baud = spec.serial.default_baudrate
    tel_bytes = tel[2]
    serial_rate = baud / 10 / tel_bytes
    bitrate = spec.can.default_bitrate
    n_slaves = len(spec.can.slave_ids)
    report_bits = n_slaves * (can_frame_bits(m.SlaveEncoders.SPEC.size) + can_frame_bits(m.SlaveCurrents.SPEC.size))
    target_bits = n_slaves * can_frame_bits(m.SlaveTargets.SPEC.size)
    print("\n| link | what one TELEMETRY cycle needs | max rate at 100 % load | at 50 % load |")
    print("| --- | --- | --- | --- |")
    print(
        f"| UART {baud / 1e6:g} Mbaud 8N1 ({baud // 10} B/s) | one {tel_bytes}-byte frame | {serial_rate:,.0f} Hz |"
        f" {serial_rate / 2:,.0f} Hz |"
    )
    print(
        f"| CAN {bitrate / 1e6:g} Mbit/s, reports only | {n_slaves}x SLAVE_ENCODERS + SLAVE_CURRENTS = "
        f"{report_bits} bits (worst-case stuffing) | {bitrate / report_bits:,.0f} Hz | "
        f"{bitrate / report_bits / 2:,.0f} Hz |"
    )
    print(
        f"| CAN {bitrate / 1e6:g} Mbit/s, reports + targets | + {n_slaves}x SLAVE_TARGETS = "
        f"{report_bits + target_bits} bits | {bitrate / (report_bits + target_bits):,.0f} Hz | "
        f"{bitrate / (report_bits + target_bits) / 2:,.0f} Hz |"
    )
    print(
        f"\nDefault telemetry_rate 100 Hz; TELEMETRY decode at {1 / tel[1]:,.0f} frames/s is "
        f"{1 / tel[1] / serial_rate:,.0f}x what the 1 Mbaud line can carry."
    )

    # ---- fault injection
    t0 = time.perf_counter()
    r = fault_injection.run_fault_injection(args.fault_frames, seed=2024)
    dt = time.perf_counter() - t0
    s = r.stats
    assert s is not None
    print(f"\n## fault injection: {r.frames:,} frames, {r.corrupted:,} corrupted ({dt:.0f} s)\n")
    print("| count | value |")
    print("| --- | --- |")
    kinds = ", ".join(f"{k} {v:,}" for k, v in sorted(r.by_kind.items()))
    for label, value in (
        ("corrupted frames by kind", kinds),
        ("intact frames sent", f"{r.good:,}"),
        ("intact frames decoded", f"{r.decoded:,}"),
        ("exceptions", f"{r.exceptions}"),
        ("corrupted messages accepted", f"{r.corrupted_accepted}"),
        ("intact frames missed", f"{r.good_missed}"),
        (
            "intact frames right after a corrupted one / decoded",
            f"{r.good_after_corrupted:,} / {r.good_after_corrupted_decoded:,}",
        ),
        ("damaged frames whose message survived intact (only a delimiter hit)", f"{r.recovered:,}"),
        (
            "decoder drops: crc / cobs / oversize / bad_length / unknown_id / bad_value",
            f"{s.crc_errors:,} / {s.cobs_errors:,} / {s.oversize:,} / {s.bad_length:,} / {s.unknown_id:,} / "
            f"{s.bad_value:,}",
        ),
        ("sequence gaps / frames lost by seq", f"{s.seq_gaps:,} / {s.lost_frames:,}"),
    ):
        print(f"| {label} | {value} |")
    print(f"\nresult: {'PASS' if r.ok else 'FAIL'}")
    return 0 if r.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
