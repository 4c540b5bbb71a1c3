"""heli_plant.recorded: a run's CSV log read back as checked columns, the one reader of plot, compare, replay
and identification: each bad file is one line naming it and the row or column."""
from __future__ import annotations

import numpy as np
import pytest

from heli_plant.recorded import LogFileError, read_columns

HEADER = "t,elevation,pitch,v_front\n"
GOOD = HEADER + "0.000,0.1,0.2,1.5\n0.002,0.11,0.21,1.6\n0.004,0.12,0.22,1.7\n"


def _file(tmp_path, data: str | bytes, name: str = "telemetry.csv"):
    p = tmp_path / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


def test_a_good_log_reads_as_its_columns(tmp_path):
    cols = read_columns(_file(tmp_path, GOOD), ("t", "pitch"), finite=True, increasing=True, min_rows=3)
    assert cols.names == ["t", "elevation", "pitch", "v_front"] and cols.rows == 3 and cols.note is None
    assert cols["t"].tolist() == [0.0, 0.002, 0.004] and cols["v_front"].tolist() == [1.5, 1.6, 1.7]
    assert all(a.dtype == np.float64 and a.shape == (3,) for a in cols.data.values()) and cols.sha256 == ""
    import hashlib
    digested = read_columns(_file(tmp_path, GOOD), digest=True)
    assert digested.sha256 == hashlib.sha256(GOOD.encode()).hexdigest()
    only = read_columns(_file(tmp_path, GOOD), columns=("pitch", "t"))
    assert list(only.data) == ["pitch", "t"] and only["pitch"].tolist() == [0.2, 0.21, 0.22]


def test_a_header_only_log_has_empty_columns(tmp_path):
    cols = read_columns(_file(tmp_path, HEADER), ("t",))
    assert cols.rows == 0 and {k: v.shape for k, v in cols.data.items()} == {n: (0,) for n in cols.names}


@pytest.mark.parametrize("data, kw, says", [
    (b"\xff\xfe\x00\x01", {}, "not a text file"),
    ("", {}, "empty (no header)"),
    ("\n\n", {}, "empty (no header)"),
    ("a,b\n1,2\n", {"required": ("t", "a")}, "header: column 't' missing (need t, a)"),
    (HEADER + "0,0.1,0.2,1.5\n0.002,abc,0.2,1.5\n", {}, "row 3: column 'elevation': 'abc' is not a number"),
    (HEADER + "0,0.1,0.2,1.5\n#0.002,0.1,0.2,1.5\n", {}, "row 3: column 't': '#0.002' is not a number"),
    (HEADER + "0,0.1,0.2,1.5\n0.002,0.1\n", {}, "row 3: 2 fields, the header has 4"),
    (HEADER + "0,0.1,0.2,1.5\n0.002,0.1\n", {"cut_last": True}, "row 3: 2 fields"),   # it has its line end
    (HEADER + "0,0.1,0.2,1.5\n0.002,0.1,nan,1.5\n", {"required": ("pitch",), "finite": True},
     "row 3: column 'pitch' is not finite"),
    (HEADER + "0,0.1,0.2,1.5\n0.002,0.1,0.2,1.5\n0.002,0.1,0.2,1.5\n", {"increasing": True},
     "row 4: column 't' does not increase"),
    (GOOD, {"min_rows": 4}, "3 data rows: too few (need at least 4)"),
])
def test_a_bad_log_is_one_line_naming_the_file_and_where(tmp_path, data, kw, says):
    p = _file(tmp_path, data)
    with pytest.raises(LogFileError) as info:
        read_columns(p, **kw)
    msg = str(info.value)
    assert msg.startswith(f"{p}: ") and says in msg and "\n" not in msg, msg


def test_what_cannot_be_read_names_the_path(tmp_path):
    with pytest.raises(LogFileError, match="is a directory, not a log file"):
        read_columns(tmp_path)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(LogFileError, match="cannot read: Not a directory"):
        read_columns(tmp_path / "afile" / "telemetry.csv")
    with pytest.raises(LogFileError, match="cannot read: No such file"):
        read_columns(tmp_path / "nowhere.csv")


def test_the_callers_error_class_is_raised(tmp_path):
    class Mine(ValueError):
        pass
    with pytest.raises(Mine, match="not a text file"):
        read_columns(_file(tmp_path, b"\xff"), error=Mine)


def test_a_last_row_without_its_line_end_is_left_out_and_said(tmp_path):
    """The logs end every row with its line end: a last row without one was being written when the writer
    stopped (its fields may be a number's first digits, "0.1" of "0.1234"), so it is left out, and said."""
    for cut in ("0.006,0.1", "0.006,0.13,0.23,1"):        # short of fields, or whole in count but cut
        p = _file(tmp_path, GOOD + cut)
        cols = read_columns(p, cut_last=True, increasing=True)
        assert cols.rows == 3 and cols["t"].tolist() == [0.0, 0.002, 0.004]
        assert cols.note == (f"{p}: row 5 cut short ({cut.count(',') + 1} of 4 fields, no line end): left out")
    with pytest.raises(LogFileError, match="row 5: 2 fields"):      # without cut_last, refused where it is
        read_columns(_file(tmp_path, GOOD + "0.006,0.1"))
    assert read_columns(_file(tmp_path, GOOD + "0.006,0.13,0.23,1")).rows == 4
    crlf = read_columns(_file(tmp_path, GOOD.replace("\n", "\r\n")), cut_last=True)   # a line end all the same
    assert crlf.rows == 3 and crlf.note is None


def test_the_readers_built_on_it_say_the_same(tmp_path):
    """replay and identification refuse a file that is not text in their own one line, as plot does."""
    from firmware_sim.identify import IdentifyError, read_run
    from firmware_sim.replay import ReplayError, read_telemetry
    p = _file(tmp_path, b"\xff\xfe\x00\x01")
    for read, err in ((read_run, IdentifyError), (read_telemetry, ReplayError)):
        with pytest.raises(err, match=f"{p}: not a text file"):
            read(p)
    body = _file(tmp_path, b"t,elevation,pitch,travel,v_front,v_back\n" + b"0,0,0,0,1,\xff\n" * 60)
    with pytest.raises(IdentifyError, match=f"{body}: not a text file"):   # past the header too
        read_run(body)


def test_a_long_log_is_parsed_without_an_object_a_row(tmp_path):
    """200,000 rows (an hour at 1 kHz is 3.6 million): read in about the memory of its numbers, not of its
    lines as Python strings."""
    import subprocess
    import sys
    rows = 200_000
    p = tmp_path / "long.csv"
    with open(p, "w") as fh:
        fh.write(HEADER)
        fh.writelines(f"{k * 0.001:.6f},0.1234567,-0.0123456,1.234\n" for k in range(rows))
    probe = ("import resource, sys; from heli_plant.recorded import read_columns; "
             "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; "
             f"c = read_columns({str(p)!r}, increasing=True); assert c.rows == {rows}; "
             "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                         cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
    grown_kb = int(out.stdout.strip())
    numbers_kb = rows * 4 * 8 // 1024
    # the numbers and numpy's parse buffers (here ~1.2x the numbers), never the lines as strings (here ~6x:
    # the file's bytes, its text, a str a line)
    assert grown_kb < 3 * numbers_kb + 4096, (grown_kb, numbers_kb, p.stat().st_size // 1024)


def test_a_byte_order_mark_is_not_part_of_the_first_column(tmp_path):
    """A log saved by a spreadsheet (UTF-8 with a byte-order mark) reads as the log: the mark made the
    first column 't' missing."""
    cols = read_columns(_file(tmp_path, b"\xef\xbb\xbf" + GOOD.encode()), ("t",), increasing=True)
    assert cols.names[0] == "t" and cols["t"].tolist() == [0.0, 0.002, 0.004]
