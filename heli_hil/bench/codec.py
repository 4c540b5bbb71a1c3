"""Codec cost per frame: the struct codec beside cantools for CAN, COBS+CRC for serial.

Issue targets: a CAN frame encoded and decoded in <= 2 us (median), a serial
frame in <= 5 us.  cantools is measured as the reference it replaces on the
per-tick path.  Run as ``python -m heli_hil.bench.codec [--quick]``.
"""
from __future__ import annotations

import sys

from drivers import protocol as p
from drivers.serial_framing import FrameDecoder, encode_frame
from heli_hil.bench.timing import print_table, time_call

COLUMNS = ["case", "median_us", "p99_us", "target_us", "calls"]


def _cases():
    """(name, callable, target_us or None) for every measured case."""
    import cantools

    db = cantools.database.load_file(str(p.DBC_PATH))
    motor = db.get_message_by_frame_id(p.MOTOR_COMMAND)
    enc_msg = db.get_message_by_frame_id(p.ENCODERS)
    cmd = p.encode_motor_command(3.25, -1.5, 17, 42)
    enc = p.encode_encoders(-200, 35, 12000, 42)
    values = {"v_front": 3.25, "v_back": -1.5, "seq": 17, "sample_ref": 42}

    enc_motor, dec_motor = p.encode_motor_command, p.decode_motor_command
    enc_encoders, dec_encoders = p.encode_encoders, p.decode_encoders
    dec = FrameDecoder()
    feed = dec.feed
    wire = encode_frame(p.MOTOR_COMMAND, cmd)

    def struct_motor():
        dec_motor(enc_motor(3.25, -1.5, 17, 42))

    def struct_encoders():
        dec_encoders(enc_encoders(-200, 35, 12000, 42))

    def cantools_motor():
        motor.decode(motor.encode(values, strict=False))

    def serial_roundtrip():
        feed(encode_frame(p.MOTOR_COMMAND, cmd))

    return [
        ("CAN MotorCommand encode+decode (struct)", struct_motor, 2.0),
        ("CAN Encoders encode+decode (struct)", struct_encoders, 2.0),
        ("CAN MotorCommand encode (struct)", lambda: enc_motor(3.25, -1.5, 17, 42), None),
        ("CAN MotorCommand decode (struct)", lambda: dec_motor(cmd), None),
        ("CAN MotorCommand encode+decode (cantools, strict=False)", cantools_motor, None),
        ("CAN MotorCommand encode (cantools, strict=False)", lambda: motor.encode(values, strict=False), None),
        ("CAN MotorCommand encode (cantools, strict=True)", lambda: motor.encode(values), None),
        ("CAN Encoders decode (cantools)", lambda: enc_msg.decode(enc), None),
        ("serial frame encode+decode (encode_frame + FrameDecoder.feed)", serial_roundtrip, 5.0),
        ("serial encode_frame", lambda: encode_frame(p.MOTOR_COMMAND, cmd), None),
        ("serial FrameDecoder.feed", lambda: feed(wire), None),
    ]


def measure(quick: bool = False) -> list[dict]:
    """One row per case: median and p99 per call in microseconds, and the issue's target where it has one."""
    n = 5_000 if quick else 50_000
    rows = []
    for name, fn, target in _cases():
        r = time_call(fn, n=n, batch=10, warmup=500 if quick else 2000)
        rows.append({"case": name, "median_us": r["median_us"], "p99_us": r["p99_us"],
                     "target_us": target, "calls": r["calls"]})
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    rows = measure(quick="--quick" in argv)
    print_table(rows, COLUMNS, title="codec cost per frame (one run on this machine; medians, not absolutes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
