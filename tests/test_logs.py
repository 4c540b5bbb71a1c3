"""What a run leaves to look at: telemetry.mcap read back with the mcap reader, and `heli-hil plot`."""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from heli_hil.cli import main
from tests._procs import REPO, clean_env
from tests._runs import write_config


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _same(csv_text: str, value) -> bool:
    v = float(csv_text)
    if not math.isfinite(v):
        return value is None
    return value == pytest.approx(v, rel=0, abs=0)   # the MCAP holds the CSV's own numbers


def _read_mcap(path):
    by_topic: dict[str, list] = {}
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            assert json.loads(schema.data)["type"] == "object"
            by_topic.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return by_topic


def test_the_mcap_equals_the_csv_logs(tmp_path):
    cfg = write_config(tmp_path, duration=2.0)
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 0
    tel = _rows(tmp_path / "l" / "telemetry.csv")
    tim = _rows(tmp_path / "l" / "timing.csv")
    got = _read_mcap(tmp_path / "l" / "telemetry.mcap")
    state, cmd, timing = got["/heli/state"], got["/heli/command"], got["/heli/timing"]
    assert len(state) == len(cmd) == len(tel) == len(timing) == len(tim) == 1000
    assert got.get("/heli/faults", []) == []
    for (ns, s), (ns2, c), (ns3, tm), row, trow in zip(state, cmd, timing, tel, tim):
        assert ns == ns2 == ns3 == round(float(row["t"]) * 1e9)       # log time = the sample's time
        for k, v in s.items():
            assert _same(row[k], v), (k, row[k], v)
        assert set(s) >= {"elevation", "pitch", "travel", "ref_elevation", "input_elevation", "sample"}
        assert _same(row["v_front"], c["v_front"]) and _same(row["v_back"], c["v_back"])
        for k, v in tm.items():
            assert _same(trow[k], v), (k, trow[k], v)


def test_a_fault_is_in_the_mcap_and_marked_on_the_plot(tmp_path):
    # the elevation encoder's sign flipped: the loop feeds back the wrong way and trips a soft limit
    cfg = write_config(tmp_path, duration=3.0, extra="[calibration]\nelevation_sign = 1\n")
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 1
    s = json.loads((tmp_path / "l" / "summary.json").read_text())
    faults = _read_mcap(tmp_path / "l" / "telemetry.mcap")["/heli/faults"]
    assert [m["kind"] for _, m in faults] == [f["kind"] for f in s["faults"]] and faults
    assert faults[0][0] == round(s["faults"][0]["t"] * 1e9)
    p = subprocess.run([sys.executable, "-m", "heli_hil", "plot", str(tmp_path / "l")], cwd=REPO, env=clean_env(),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    png = tmp_path / "l" / "plot.png"
    assert p.stdout.strip() == str(png) and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_writes_png_and_html_and_refuses_bad_input(tmp_path):
    cfg = write_config(tmp_path, duration=1.0, extra="[log]\nmcap = false\n")
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 0
    assert not (tmp_path / "l" / "telemetry.mcap").exists()       # [log] mcap = false is honoured
    assert main(["plot", str(tmp_path / "l"), "--out", str(tmp_path / "p.html")]) == 0
    page = (tmp_path / "p.html").read_text()
    # self-contained: the figure embedded, nothing fetched from anywhere
    assert "data:image/png;base64," in page and "<table>" in page and "://" not in page

    def bad(*args):
        p = subprocess.run([sys.executable, "-m", "heli_hil", "plot", *args], cwd=REPO, env=clean_env(),
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
        return p.stderr
    assert "telemetry.csv" in bad(str(tmp_path / "nowhere"))
    assert "--out" in bad(str(tmp_path / "l"), "--out", str(tmp_path / "no-dir" / "p.png"))
    assert "--out" in bad(str(tmp_path / "l"), "--out", str(tmp_path / "p.pdf"))


def test_a_due_flush_waits_for_the_loop_but_never_for_ever(tmp_path):
    """Rows reach the kernel when the loop calls flush_due() after its tick; a due flush nobody takes
    is done by the row at the next flush point, so a writer without a loop still reaches the file."""
    from heli_hil.telemetry import CsvLog
    p = tmp_path / "x.csv"
    log = CsvLog(p, ("a",), "%d\n", flush_every=3)
    lines = lambda: len(p.read_text().splitlines()) - 1
    for i in range(3):
        log._write((i,))
    assert lines() == 0           # due, not done inside the row
    log.flush_due()
    assert lines() == 3
    log.flush_due()               # nothing due: nothing written
    for i in range(5):
        log._write((i,))
    assert lines() == 3           # a flush due at row 6, not taken
    log._write((5,))
    assert lines() == 9           # row 9, the next flush point, does it
    log.close()
    assert lines() == 9


@pytest.mark.parametrize("text, field, value", [
    ("0.123", "pitch", 0.123), ("-1.5e-05", "pitch", -1.5e-05), ("0", "pitch", 0), ("-0", "pitch", -0.0), ("-0.000000", "pitch", -0.0), ("-0.5", "pitch", -0.5),
    ("nan", "pitch", None), ("inf", "pitch", None), ("-inf", "pitch", None), ("1.", "pitch", 1.0),
    (".5", "pitch", 0.5), ("+2", "pitch", 2.0), ("7", "sample", 7), ("7.0", "sample", 7), ("1e3", "sample", 1000),
])
def test_an_mcap_message_holds_the_value_its_csv_text_reads_as_json_can(text, field, value):
    """The CSV's digits go into the JSON as they are only where they are a JSON number (an integer
    column's an integer); anything else (nan, inf, a float's other spellings) goes through its value."""
    from heli_hil.mcap_log import _encoder
    got = json.loads(_encoder(["t", field], [0, 1])(["0.5", text]))
    assert got == {"t": 0.5, field: value}
    assert type(got[field]) is int if field == "sample" else got[field] is None or math.copysign(1, got[field]) == \
        math.copysign(1, value)
