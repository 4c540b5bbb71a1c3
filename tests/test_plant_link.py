"""The PIL plant link without QEMU: heli-rig plant's stepping, counts, framing and logs; the board's config header.

What the firmware on the emulated Cortex-M gets over UART1 must be what the virtual rig's own firmware
reads from its encoders: the same model stepped with the same zero-order hold and the same counts
(rules.encoder_counts).  tests/test_pil.py flies it in QEMU; these run everywhere.
"""
from __future__ import annotations

import csv
import json
import math
import os
import select
import signal
import sys
import time
import tty

from drivers import protocol as P
from drivers.serial_framing import FrameDecoder, encode_frame
from firmware_sim import board_config
from heli_plant.models import make_plant
from firmware_sim.plant_link import (PLANT_ENCODERS, PLANT_SAMPLE, STATE_ARMED, PlantServer, decode_plant_encoders,
                                     encode_plant_sample, is_plant_frame)
from firmware_sim.rig_config import load_rig_config
from firmware_sim.rules import encoder_counts
from tests._procs import REPO, Child


def _reference(setup):
    plant = make_plant(setup.params)
    p = plant.params
    off = (math.radians(p.elevation_offset_deg), math.radians(p.pitch_offset_deg))
    return plant, plant.angles[0], off


def test_the_plant_steps_one_period_a_sample_number_and_answers_the_virtual_rigs_counts():
    setup = load_rig_config(None)
    server = PlantServer(setup)
    ref, eps0, off = _reference(setup)
    T = setup.firmware.sample_period
    sign = setup.firmware.elevation_sign
    # sample numbers 100, 101, 102, then 105 (three periods at one voltage: the zero-order hold), 105 again
    seq = [(100, 0, 0, 0), (101, 9000, 8000, 1), (102, 9000, 8000, 1), (105, 12000, 11000, 2), (105, 12000, 11000, 2)]
    steps = [0, 1, 1, 3, 0]
    for (sample, vf, vb, s), n in zip(seq, steps):
        reply = server.on_sample(encode_plant_sample(sample, vf, vb, s, STATE_ARMED), 0.0)
        for _ in range(n):
            ref.step(vf / 1000.0, vb / 1000.0, T)
        e, r, t, answered = decode_plant_encoders(reply)
        assert answered == sample
        eps, rho, lam = ref.angles
        want = encoder_counts(sign, eps0, off, eps, rho, lam)
        assert (e, r, t) == tuple(((c + 0x8000) & 0xFFFF) - 0x8000 for c in want)
    c = server.counters
    assert (c.samples, c.steps, c.gaps, c.gap_periods, c.duplicates) == (5, 5, 1, 2, 1)
    assert server.sample == 105 and server.n == 5


def test_the_plant_links_frames_are_its_own():
    assert is_plant_frame(PLANT_SAMPLE, 8) and is_plant_frame(PLANT_ENCODERS, 8)
    assert not is_plant_frame(P.MOTOR_COMMAND, 8) and not is_plant_frame(PLANT_SAMPLE, 7)
    # the rig protocol's decoder drops a plant frame, and the plant link's drops a rig frame
    assert FrameDecoder().feed(encode_frame(PLANT_SAMPLE, encode_plant_sample(1, 0, 0, 0, 0))) == []
    assert FrameDecoder(known=is_plant_frame).feed(encode_frame(P.MOTOR_COMMAND,
                                                               P.encode_motor_command(15, 15, 1, 0))) == []


def test_heli_rig_plant_serves_a_pty_logs_every_sample_and_ignores_host_frames(tmp_path):
    with Child([sys.executable, "-m", "firmware_sim", "plant", "--bus", "serial:pty",
                "--log-dir", str(tmp_path)]) as plant:
        port = plant.wait_for_line("heli-rig plant: serial port", timeout=60).split()[-1]
        plant.wait_for_line("heli-rig plant: ready", timeout=60)
        fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(fd)
        dec = FrameDecoder(known=is_plant_frame)
        got = []
        try:
            os.write(fd, encode_frame(P.MOTOR_COMMAND, P.encode_motor_command(15.0, 15.0, 1, 0)))  # not the plant's
            for k in range(20):
                os.write(fd, encode_frame(PLANT_SAMPLE, encode_plant_sample(k, 5000, 5000, k, STATE_ARMED)))
                deadline = time.monotonic() + 10
                while len(got) <= k and time.monotonic() < deadline:
                    if select.select([fd], [], [], 0.5)[0]:
                        got += dec.feed(os.read(fd, 4096))
        finally:
            os.close(fd)
        assert [decode_plant_encoders(p)[3] for _, p in got] == list(range(20))
        rows = list(csv.DictReader(open(tmp_path / "plant_log.csv")))   # flushed as written: read while running
        assert [int(r["sample"]) for r in rows] == list(range(20))
        plant.send_signal(signal.SIGTERM)
        assert plant.wait(timeout=20) == 0
    s = json.loads((tmp_path / "plant_summary.json").read_text())
    assert s["counters"]["samples"] == 20 and s["counters"]["steps"] == 19 and s["counters"]["rejected"] == 1
    assert s["voltages"] == [5.0, 5.0] and s["model"] == "full"


def test_heli_rig_plant_refuses_a_bus_that_is_not_serial():
    c = Child([sys.executable, "-m", "firmware_sim", "plant", "--bus", "can:virtual:x"])
    assert c.wait(timeout=60) == 2
    assert "serial line" in c.stderr_text() and c.stderr_text().count("\n") == 1


def test_the_committed_firmware_configuration_is_the_default_rigs():
    """firmware/app/rig_config_default.h is what board_config generates for the default rig."""
    assert board_config.render(None) == (REPO / "firmware" / "app" / "rig_config_default.h").read_text()
