"""What a run leaves to look at: telemetry.mcap read back with the mcap reader, and `heli-hil plot`."""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import pytest
from hypothesis import given, settings, strategies as st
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
    assert "is a directory" in bad(str(tmp_path / "l"), "--out", str(tmp_path))
    assert "is a directory" in bad(str(tmp_path / "l"), "--out", str(tmp_path / "q.html") + "/")   # (was a file)
    assert not (tmp_path / "q.html").exists()
    assert main(["plot", str(tmp_path / "l"), "--out", str(tmp_path / "P.PNG")]) == 0   # the extension's case
    assert (tmp_path / "P.PNG").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """A real 1 s run's log directory, for the damaged copies below."""
    tmp = tmp_path_factory.mktemp("flown")
    cfg = write_config(tmp, duration=1.0, extra="[log]\nmcap = false\n")
    assert main(["run", str(cfg), "--log-dir", str(tmp / "l")]) == 0
    return tmp / "l"


def _damaged(flown, tmp_path, name: str, data: bytes):
    import shutil
    d = tmp_path / "d"
    shutil.copytree(flown, d)
    (d / name).write_bytes(data)
    return d


def _field(text: bytes, row: int, name: str, value: bytes) -> bytes:
    """``text`` with column ``name`` of its line ``row`` (1-based, the header line 1) replaced by ``value``."""
    lines = text.split(b"\n")
    col = lines[0].decode().split(",").index(name)
    fields = lines[row - 1].split(b",")
    fields[col] = value
    lines[row - 1] = b",".join(fields)
    return b"\n".join(lines)


def _cut(text: bytes) -> bytes:
    """The first half of a log's bytes: its last row cut mid-field, as a flight killed mid-write leaves it."""
    half = text[:len(text) // 2]
    half = half[:-2] if half.endswith(b"\n") else half
    assert not half.endswith(b"\n") and half.count(b"\n") > 5
    return half


@pytest.mark.parametrize("name, damage, says", [
    ("telemetry.csv", lambda b: _field(b, 5, "t", b"abc"), "row 5: column 't': 'abc' is not a number"),
    ("telemetry.csv", lambda b: _field(b, 7, "pitch", b"1.5.2"), "row 7: column 'pitch': '1.5.2' is not a number"),
    ("telemetry.csv", lambda b: _field(b, 9, "v_back", b""), "row 9: column 'v_back': '' is not a number"),
    ("telemetry.csv", lambda b: b"\xff\xfe\x00\x01", "telemetry.csv: not a text file"),
    ("telemetry.csv", lambda b: b"garbage,,,\n", "header: column 't' missing"),
    ("telemetry.csv", lambda b: b.split(b"\n", 1)[0] + b"\n", "no rows"),
    ("timing.csv", lambda b: b"\xff", "timing.csv: not a text file"),
])
def test_a_damaged_log_is_one_line_exit_2(flown, tmp_path, capsys, name, damage, says):
    d = _damaged(flown, tmp_path, name, damage((flown / name).read_bytes()))
    assert main(["plot", str(d), "--out", str(tmp_path / "p.png")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and says in err, err
    assert not (tmp_path / "p.png").exists()


@pytest.mark.parametrize("name, damage, says", [
    ("telemetry.csv", _cut, "cut short"),
    ("timing.csv", _cut, "cut short"),
    ("summary.json", lambda b: b"{not json", "summary.json: not read"),
    ("summary.json", lambda b: b"[1, 2]", "not a run's summary"),
    ("events.csv", lambda b: b"\xff\xfe", "events.csv: not read"),
])
def test_what_a_damaged_log_leaves_is_still_drawn_and_said(flown, tmp_path, capsys, name, damage, says):
    """A cut last row (a flight killed mid-write) is left out, an unreadable summary or events file drawn
    without: the plot is made, and stderr says what it left out, one line each."""
    src = flown / name
    d = _damaged(flown, tmp_path, name, damage(src.read_bytes() if src.exists() else b""))
    assert main(["plot", str(d), "--out", str(tmp_path / "p.png")]) == 0
    out, err = capsys.readouterr()
    assert (tmp_path / "p.png").stat().st_size > 0 and out.strip() == str(tmp_path / "p.png")
    assert len(err.strip().splitlines()) == 1 and says in err and "Traceback" not in err, err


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


#: spellings a log can hold (or a hand-edited one), each checked against the per-field reference: those of
#: _FAST_* go as they are (JSON numbers) or are null (nan/inf/-inf) in the row match, the others (negative
#: zeros, float's other spellings, an integer column's non-integers) through the reference
_FAST_FLOATS = ("nan", "inf", "-inf", "0", "0.0", "0e-05", "-0.000001", "1e-05", "-2.5e+10", "1E5", "1e400",
                "2.000", "123456789012345678901234567890.12345678901234567890123", "-98765432109876543210987654321")
_SLOW_FLOATS = ("-0", "-0.0", "-0.000000", "-0e-05", "-0.0E+00", "-0e5", "1.", ".5", "-.5", "+2", "01", "-01.5",
                "1.e5", "NaN", "-nan", "+inf", "Infinity", " 1", "1_000")
_FAST_INTEGERS = ("7", "-0", "0", "-3", "123456789012345678901234567890")
_SLOW_INTEGERS = ("7.0", "7e0", "+7", "007", "1e3", "-0.0")
_FAST_TIMES, _SLOW_TIMES = ("2.5E+1", "0.5e-3"), ("-0", "-0.000000", "1.", ".5", "+2", "01")   # t: never nan


def _plain_telemetry(i):
    from heli_hil.telemetry import TELEMETRY_COLUMNS
    v = {"t": "%.6f" % (i / 1000), "sample": "%d" % (i + 5), "rig_flags": "9", "input_travel": "nan"}
    return [v.get(c, "%.7g" % (0.1 * (j + 1) * (-1) ** j * (i + 1))) for j, c in enumerate(TELEMETRY_COLUMNS)]


def _plain_timing(i):
    return ["%d" % i, "0.0", "%.1f" % (50 + i), "58.2", "0", "%d" % (i // 7)]


def _with_awkward_fields(columns, plain, rows, slow):
    """To ``rows``: for each column and each spelling of it, a plain row and one with that field so spelt;
    to ``slow``: the rows the reference must take."""
    from heli_hil.mcap_log import INTEGER_FIELDS
    for c, col in enumerate(columns):
        fast, awkward = (_FAST_TIMES, _SLOW_TIMES) if col == "t" else \
            (_FAST_INTEGERS, _SLOW_INTEGERS) if col in INTEGER_FIELDS else (_FAST_FLOATS, _SLOW_FLOATS)
        for text in fast + awkward:
            rows.append(plain(len(rows)))
            rows.append(plain(len(rows)))
            rows[-1][c] = text
            if text in awkward:
                slow.append(tuple(rows[-1]))


def test_the_fast_path_writes_the_per_field_encoders_bytes(tmp_path, monkeypatch):
    """Every message of an MCAP written from logs mixing plain rows and rows with one awkward field each
    (in each column): its data byte for byte what the per-field reference gives the same row, sequence and
    log/publish time as ever; the plain rows through the row match, the awkward ones through the reference."""
    import heli_hil.mcap_log as m
    from heli_hil.telemetry import TELEMETRY_COLUMNS, TIMING_COLUMNS
    tel, tim, slow_tel, slow_tim = [], [], [], []
    _with_awkward_fields(TELEMETRY_COLUMNS, _plain_telemetry, tel, slow_tel)
    _with_awkward_fields(TIMING_COLUMNS, _plain_timing, tim, slow_tim)
    assert len(tim) < len(tel)
    tim += [_plain_timing(i) for i in range(len(tim), len(tel))]
    lines = [",".join(r) for r in [TELEMETRY_COLUMNS] + tel]
    lines[4] = ",".join(f'"{x}"' for x in tel[3])        # quoted fields: csv reads the same row
    (tmp_path / "telemetry.csv").write_text("".join(line + "\n" for line in lines))
    (tmp_path / "timing.csv").write_text("".join(",".join(r) + "\n" for r in [TIMING_COLUMNS] + tim))

    reference = m._encoder
    slow_rows: dict[tuple, list] = {}

    def counted(fields, positions):            # the reference, noting the rows the row encoder gives it
        encode = reference(fields, positions)
        return lambda row: (slow_rows.setdefault(tuple(fields), []).append(tuple(row)), encode(row))[1]
    monkeypatch.setattr(m, "_encoder", counted)
    path = m.write_mcap(tmp_path, faults=[{"t": 0.5, "phase": "run", "kind": "limit", "detail": "x"}])
    monkeypatch.undo()

    idx = {f: TELEMETRY_COLUMNS.index(f) for f in TELEMETRY_COLUMNS}
    state_fields = [f for f in m.STATE_FIELDS if f in idx]
    state = reference(state_fields, [idx[f] for f in state_fields])
    cmd = reference(m.COMMAND_FIELDS, [idx[f] for f in m.COMMAND_FIELDS])
    timing = reference(TIMING_COLUMNS, range(len(TIMING_COLUMNS)))
    want = []
    for seq, (row, trow) in enumerate(zip(tel, tim)):
        ns = int(round(float(row[0]) * 1e9))
        want += [("/heli/state", seq, ns, ns, state(row)), ("/heli/command", seq, ns, ns, cmd(row)),
                 ("/heli/timing", seq, ns, ns, timing(trow))]
    with open(path, "rb") as fh:
        got = [(c.topic, msg.sequence, msg.log_time, msg.publish_time, msg.data)
               for _, c, msg in make_reader(fh).iter_messages(log_time_order=False)]
    assert got.pop() == ("/heli/faults", 0, 500_000_000, 500_000_000,
                         b'{"t": 0.5, "phase": "run", "kind": "limit", "detail": "x"}')
    assert len(got) == len(want) == 3 * len(tel)
    for g, w in zip(got, want):
        assert g == w, (g, w)
    # both paths ran in the one write: the awkward rows (each of both messages) and only them by the reference
    assert slow_rows == {tuple(state_fields): slow_tel, m.COMMAND_FIELDS: slow_tel, TIMING_COLUMNS: slow_tim}


@given(st.lists(st.tuples(st.sampled_from(_FAST_FLOATS + _SLOW_FLOATS + ("0.5", "-1.25e-07", "3", "7")),
                          st.sampled_from(_FAST_INTEGERS + _SLOW_INTEGERS + ("1,0", "-")), st.text(max_size=5)),
                min_size=1, max_size=4))
@settings(max_examples=300, deadline=None)
def test_the_row_encoder_gives_the_per_field_encoders_bytes(fields):
    """Any row of numbers and integers, with a column no message takes (commas and all) between them: the
    row encoder's messages are the per-field reference's, whichever path it takes."""
    from heli_hil.mcap_log import _encoder, _row_encoder
    integer = ("sample", "rig_flags", "tick", "missed_total")
    columns = ["t"] + [c for i in range(len(fields)) for c in (f"x{i}", integer[i], f"note{i}")]
    row = ["0.5"] + [text for x, n, note in fields for text in (x, n, note)]
    mine = [f for f in columns if not f.startswith("note")]
    messages = [(mine, [columns.index(f) for f in mine]), (["t", "x0"], [0, 1]), (["t"], [0]), ([], [])]
    try:
        want = [_encoder(f, p)(row) for f, p in messages]
    except ValueError:                          # an integer column's "1,0" or "-": the reference fails, so must it
        with pytest.raises(ValueError):
            _row_encoder(columns, *messages)(row)
        return
    encode = _row_encoder(columns, *messages)
    assert encode(row) == want
    if not any("," in text for text in row):    # a row as its line (heli_hil.log_beside): the same messages
        assert encode.line(",".join(row)) == want
