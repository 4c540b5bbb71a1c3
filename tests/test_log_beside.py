"""A long lockstep flight's logs written beside it (heli_hil.log_beside): its rows packed in the loop, and
telemetry.csv, timing.csv and telemetry.mcap formatted from them by a child process, byte for byte what the
flight's own writers give."""
from __future__ import annotations

import csv
import json
import math
import os
import signal
import struct
import subprocess
import sys
import time

import pytest
from hypothesis import given, settings, strategies as st

from heli_hil.cli import main
from heli_hil.telemetry import (TELEMETRY_COLUMNS, TIMING_COLUMNS, TelemetryLog, TimingLog, format_rows,
                                rows_path)
from tests._procs import REPO, clean_env
from tests._runs import write_config


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _beside(monkeypatch, min_rows: int = 0) -> list[bool]:
    """Logs beside every lockstep flight of ``min_rows`` ticks or more, on "two CPUs"; the list records
    what each run's Follower.finish returned."""
    from heli_hil import log_beside
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(log_beside, "FOLLOW_MIN_ROWS", min_rows)
    seen = []
    real = log_beside.Follower.finish

    def finish(self, faults, timeout_s=120.0):
        ok = real(self, faults, timeout_s)
        seen.append(ok)
        return ok
    monkeypatch.setattr(log_beside.Follower, "finish", finish)
    return seen


def _read_mcap(path):
    from mcap.reader import make_reader
    by_topic: dict[str, list] = {}
    with open(path, "rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages():
            by_topic.setdefault(channel.topic, []).append(message.log_time)
    return by_topic


def _leftovers(d) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.startswith("."))


def _packed_from_csv(d) -> None:
    """The rows files a binary log would have left for the CSVs in ``d`` (their values packed: formatting
    them again gives the same text, the formats' digits being fewer than a float64's), the CSVs cut to their
    headers, as the child finds them beside a flight."""
    for name, columns in (("telemetry.csv", TELEMETRY_COLUMNS), ("timing.csv", TIMING_COLUMNS)):
        path = d / name
        lines = path.read_text().splitlines()
        pack = struct.Struct("<%dd" % len(columns)).pack
        rows_path(path).write_bytes(b"".join(pack(*map(float, ln.split(","))) for ln in lines[1:]))
        path.write_text(lines[0] + "\n")


# -- the packed rows ------------------------------------------------------------------------------------

_VALUE = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                   st.sampled_from([0.0, -0.0, 0.5, 2.5e-7, -5e-7, 1e16, 123456.5, 9.999995, 0.0000005]))
_INT = st.integers(min_value=-(2 ** 53), max_value=2 ** 53)


@given(st.lists(st.tuples(st.lists(_VALUE, min_size=12, max_size=12), _INT, _INT, st.lists(_VALUE, min_size=3,
                                                                                          max_size=3)),
                min_size=1, max_size=30),
       st.lists(st.tuples(_INT, st.lists(_VALUE, min_size=4, max_size=4), _INT), min_size=1, max_size=30))
@settings(max_examples=200, deadline=None)
def test_a_packed_row_formats_to_the_bytes_the_row_itself_does(tmp_path_factory, tel_rows, tim_rows):
    """Any values a row can hold (nan, inf, -0.0, ties, integers up to 2**53 in the %d columns) written
    binary and formatted from the rows file give the CSV the text writer gives: telemetry and timing."""
    d = tmp_path_factory.mktemp("rows")
    tel = [(*a[:12], s, f, *b) for a, s, f, b in tel_rows]
    tim = [(k, *v, m) for k, v, m in tim_rows]
    for binary in (False, True):
        t = TelemetryLog(d / f"t{binary}.csv", 1000.0, binary=binary)
        g = TimingLog(d / f"g{binary}.csv", 1000.0, binary=binary)
        for row in tel:
            t.row(*row)
        for k, a, b, c, e, m in tim:
            g.row(k, a / 1e6, b / 1e6, c / 1e6, e / 1e6, m)
        for log in (t, g):
            log.close()
            if binary:
                assert rows_path(log.path).exists()
                log.format_now()
                assert not rows_path(log.path).exists()
    assert (d / "tTrue.csv").read_bytes() == (d / "tFalse.csv").read_bytes()
    assert (d / "gTrue.csv").read_bytes() == (d / "gFalse.csv").read_bytes()


def test_a_binary_log_flushes_when_the_loop_says_and_never_holds_more_than_two_flushes(tmp_path):
    """As the text log: a block reaches the rows file when the loop calls flush_due() after a flush point; a
    due flush nobody takes is written when the block of two flushes is full, so nothing is lost or grows."""
    p = tmp_path / "x.csv"
    log = TimingLog(p, 100.0, binary=True)       # 5 rows a flush, phase 2: due at rows 3, 8, 13, ...
    rec = 8 * len(TIMING_COLUMNS)
    size = lambda: rows_path(p).stat().st_size // rec
    for k in range(3):
        log.row(k, 0, 0, 0, 0, 0)
    assert size() == 0 and p.read_text() == ",".join(TIMING_COLUMNS) + "\n"
    log.flush_due()
    assert size() == 3
    log.flush_due()
    assert size() == 3
    for k in range(3, 13):
        log.row(k, 0, 0, 0, 0, 0)                 # due at 8, not taken: the block holds 10 rows
    assert size() == 3
    log.row(13, 0, 0, 0, 0, 0)                    # the eleventh row finds it full and writes it first
    assert size() == 13
    log.close()
    assert size() == 14
    assert [r[0] for r in struct.iter_unpack("<%dd" % len(TIMING_COLUMNS), rows_path(p).read_bytes())] == \
        [float(k) for k in range(14)]


def test_the_child_takes_a_growing_rows_files_whole_records(tmp_path):
    from heli_hil.log_beside import _Records
    path = tmp_path / "r"
    rec = struct.Struct("<2d")
    with open(path, "wb", buffering=0) as fh:
        records = _Records(path, "%g;%d\n", 2)
        assert records.take() == []
        fh.write(rec.pack(1.5, 2) + rec.pack(-0.0, 3)[:5])
        assert records.take() == ["1.5;2\n"]
        assert records.take() == []
        fh.write(rec.pack(-0.0, 3)[5:])
        assert records.take() == ["-0;3\n"]
        records.close()
    assert format_rows("%g;%d\n", 2, rec.pack(math.inf, 7)) == ["inf;7\n"]


# -- flights -------------------------------------------------------------------------------------------

def _own_and_beside(tmp_path, monkeypatch, cfg, code: int):
    """``cfg`` flown twice with the same exit code: its logs in its own process (``own``), then beside it;
    telemetry.csv byte for byte the same.  Returns the second run's log directory."""
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "own")]) == code
    seen = _beside(monkeypatch)
    d = tmp_path / "beside"
    assert main(["run", str(cfg), "--log-dir", str(d)]) == code
    assert seen == [True]
    assert (d / "telemetry.csv").read_bytes() == (tmp_path / "own" / "telemetry.csv").read_bytes()
    return d


@pytest.mark.parametrize("mcap", [True, False], ids=["with telemetry.mcap", "without"])
def test_a_flights_logs_written_beside_it_are_those_it_writes_itself(tmp_path, monkeypatch, mcap):
    """The same lockstep flight, its logs beside it and in its own process: telemetry.csv byte for byte
    (timing.csv holds the wall clock: its rows, tick for tick), no rows file left, and with MCAP the file
    ``write_mcap`` gives from those CSVs afterwards."""
    from heli_hil.mcap_log import write_mcap
    extra = "" if mcap else "[log]\nmcap = false\n"
    d = _own_and_beside(tmp_path, monkeypatch, write_config(tmp_path, duration=3.0, extra=extra), 0)
    own_t, beside_t = _rows(tmp_path / "own" / "timing.csv"), _rows(d / "timing.csv")
    assert [r["tick"] for r in beside_t] == [r["tick"] for r in own_t] and len(own_t) == 1500
    assert _leftovers(d) == []
    s = json.loads((d / "summary.json").read_text())
    assert (s["log_writer"], s["log_writer_note"]) == ("beside", None)
    assert json.loads((tmp_path / "own" / "summary.json").read_text())["log_writer"] == "flight"
    if mcap:
        beside = (d / "telemetry.mcap").read_bytes()
        write_mcap(d, s["faults"])
        assert (d / "telemetry.mcap").read_bytes() == beside
        assert len(_read_mcap(d / "telemetry.mcap")["/heli/state"]) == len(beside_t) == 1500
    else:
        assert not (d / "telemetry.mcap").exists()


#: a process with a second thread, really (a scope's or a control channel's, in a flight): the writer beside
#: it is started afresh, not forked
_WITH_A_THREAD = ("import sys, threading; ev = threading.Event(); "
                  "threading.Thread(target=ev.wait, daemon=True).start(); "
                  "from heli_hil.cli import main; sys.exit(main(sys.argv[1:]))")


def _two_cpus() -> None:
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one CPU: a flight's logs are written in its own process (nothing beside it)")


@pytest.mark.parametrize("start", ["fork", "exec"])
def test_the_writer_beside_a_flight_forked_or_started_afresh_gives_the_flights_own_files(tmp_path, start):
    """A real `heli-hil run` of FOLLOW_MIN_ROWS ticks: alone in its process, its writer is forked; with another
    thread in the process, started afresh.  Either way telemetry.csv is the bytes the flight writes itself
    (``[log] beside = false``), timing.csv has its ticks, telemetry.mcap is what ``write_mcap`` makes of the
    CSVs, and summary.json says how the writer started."""
    from heli_hil.log_beside import FOLLOW_MIN_ROWS
    from heli_hil.mcap_log import write_mcap
    _two_cpus()
    duration = FOLLOW_MIN_ROWS / 500.0   # the short scenario's 500 Hz
    own_cfg = write_config(tmp_path, duration=duration, extra="[log]\nbeside = false\n", name="own.toml")
    cfg = write_config(tmp_path, duration=duration)
    prefix = ["-m", "heli_hil"] if start == "fork" else ["-c", _WITH_A_THREAD]
    for c, d in ((own_cfg, tmp_path / "own"), (cfg, tmp_path / "beside")):
        p = subprocess.run([sys.executable, *(["-m", "heli_hil"] if c is own_cfg else prefix), "run", str(c),
                            "--log-dir", str(d)], cwd=REPO, env=clean_env(), capture_output=True, text=True,
                           timeout=300)
        assert p.returncode == 0, p.stderr[-2000:]
    own, d = tmp_path / "own", tmp_path / "beside"
    s = json.loads((d / "summary.json").read_text())
    assert (s["log_writer"], s["log_writer_note"], s["log_writer_start"]) == ("beside", None, start)
    assert json.loads((own / "summary.json").read_text())["log_writer_start"] is None
    assert (d / "telemetry.csv").read_bytes() == (own / "telemetry.csv").read_bytes()
    assert [r["tick"] for r in _rows(d / "timing.csv")] == [r["tick"] for r in _rows(own / "timing.csv")]
    assert len(_rows(d / "timing.csv")) == FOLLOW_MIN_ROWS
    beside = (d / "telemetry.mcap").read_bytes()
    write_mcap(d, s["faults"])
    assert (d / "telemetry.mcap").read_bytes() == beside and _leftovers(d) == []


def test_a_forked_writer_holds_none_of_the_flights_descriptors(tmp_path):
    """Forked, the child keeps nothing of the flight's process open but what the exec'd one has: its control
    pipe as stdin (the flight's end of it the only other), /dev/null, its stderr pipe, and the files it opens
    itself in the log directory; not the flight's sockets, nor its own end of the control pipe (with it, a
    flight killed would never end the child)."""
    cfg = write_config(tmp_path, duration=1.0, extra="[log]\nmcap = false\n")
    d = tmp_path / "l"
    assert main(["run", str(cfg), "--log-dir", str(d)]) == 0
    _packed_from_csv(d)
    script = f"""
import json, os, socket, sys, time
from pathlib import Path
from heli_hil.log_beside import Follower, rows_path
d = Path({str(d)!r})
held = socket.socket(socket.AF_INET, socket.SOCK_STREAM); held.bind(("127.0.0.1", 0)); held.listen()
r, w = os.pipe()
f = Follower(d, mcap=False)
pid = f._proc.pid
fds = {{}}
end = time.monotonic() + 60
def listing():
    got = {{}}
    for n in os.listdir(f"/proc/{{pid}}/fd"):
        try:
            got[int(n)] = os.readlink(f"/proc/{{pid}}/fd/{{n}}")
        except FileNotFoundError:
            pass
    return got
while str(rows_path(d / "timing.csv")) not in fds.values():   # the child past its start: its own files open
    assert time.monotonic() < end
    fds = listing()
# taken again, whole, once past its start: the listing that saw its files was read one link at a time while
# the child was setting up, so a low descriptor could read as it was before the child's dup2 (fd 0 as the
# inherited /dev/null) and a higher one as a file it opened after
fds = listing()
ctl = os.stat(f"/proc/{{pid}}/fd/0").st_ino
flags = int(open(f"/proc/{{pid}}/fdinfo/0").read().split("flags:")[1].split()[0], 8)
print(json.dumps({{"start": f.start, "fds": fds, "ctl_is_ours": ctl == os.fstat(f._proc._ctl).st_ino,
                  "stdin_read_only": flags & os.O_ACCMODE == os.O_RDONLY,
                  "ours": [os.readlink(f"/proc/self/fd/{{x}}") for x in (held.fileno(), r, w)],
                  "finished": f.finish([])}}))
"""
    p = subprocess.run([sys.executable, "-c", script], cwd=REPO, env=clean_env(), capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    got = json.loads(p.stdout)
    fds = {int(k): v for k, v in got["fds"].items()}
    assert got["start"] == "fork" and got["finished"] is True and got["ctl_is_ours"] and got["stdin_read_only"]
    assert fds[0].startswith("pipe:") and fds[1] == os.devnull and fds[2].startswith("pipe:")
    assert all(target.startswith(str(d) + os.sep) for fd, target in fds.items() if fd > 2), fds
    assert not set(got["ours"]) & set(fds.values())


def test_a_flight_stopped_on_a_fault_gets_its_logs_beside_it_to_the_fault(tmp_path, monkeypatch):
    from heli_hil.mcap_log import write_mcap
    cfg = write_config(tmp_path, duration=4.0, extra="[calibration]\nelevation_sign = 1\n")
    d = _own_and_beside(tmp_path, monkeypatch, cfg, 1)
    beside = (d / "telemetry.mcap").read_bytes()
    faults = json.loads((d / "summary.json").read_text())["faults"]
    assert faults
    write_mcap(d, faults)
    assert (d / "telemetry.mcap").read_bytes() == beside
    assert _leftovers(d) == []


def test_a_child_that_fails_leaves_the_flight_to_write_its_logs_after_it(tmp_path, monkeypatch, capsys):
    from heli_hil import log_beside
    _beside(monkeypatch)
    real_init = log_beside.Follower.__init__

    def broken(self, log_dir, mcap=True):
        real_init(self, log_dir, mcap)
        self._proc.kill()   # the child gone mid-flight (killed, or out of memory)
    monkeypatch.setattr(log_beside.Follower, "__init__", broken)
    cfg = write_config(tmp_path, duration=2.0)
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "l")]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if "beside the flight" in ln]
    assert len(err) == 1 and "failed" in err[0] and "writing telemetry.csv, timing.csv after the flight" in err[0], err
    d = tmp_path / "l"
    assert len(_rows(d / "telemetry.csv")) == len(_rows(d / "timing.csv")) == 1000
    assert len(_read_mcap(d / "telemetry.mcap")["/heli/state"]) == 1000 and _leftovers(d) == []
    s = json.loads((d / "summary.json").read_text())
    assert s["log_writer"] == "flight" and "failed" in s["log_writer_note"]


def test_a_child_that_cannot_start_leaves_the_flight_to_write_its_logs(tmp_path, monkeypatch, capsys):
    """The rows packed all the same (the decision is the run's, made before the child), formatted by the
    flight afterwards, said in one line and in summary.json."""
    from heli_hil import log_beside
    _beside(monkeypatch)

    def no_child(self, log_dir, mcap=True):
        raise OSError(11, "no processes left")   # what Popen raises when fork fails
    monkeypatch.setattr(log_beside.Follower, "__init__", no_child)
    cfg = write_config(tmp_path, duration=2.0)
    d = tmp_path / "own"
    assert main(["run", str(cfg), "--log-dir", str(d)]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if "beside the flight" in ln]
    assert len(err) == 1 and "could not start" in err[0] and "no processes left" in err[0], err
    s = json.loads((d / "summary.json").read_text())
    assert s["log_writer"] == "flight" and "could not start" in s["log_writer_note"]
    assert len(_rows(d / "telemetry.csv")) == 1000 and (d / "telemetry.mcap").exists() and _leftovers(d) == []


def test_the_child_finishes_the_csvs_and_leaves_no_mcap_when_the_flight_process_is_gone(tmp_path):
    """Its pipe closed with no faults in it (the flight's process killed): the CSVs get every row that reached
    the rows files, the rows files go, no telemetry.mcap and no part file."""
    cfg = write_config(tmp_path, duration=1.0, extra="[log]\nmcap = false\n")
    d = tmp_path / "l"
    assert main(["run", str(cfg), "--log-dir", str(d)]) == 0
    want = {n: (d / n).read_bytes() for n in ("telemetry.csv", "timing.csv")}
    _packed_from_csv(d)
    p = subprocess.run([sys.executable, "-m", "heli_hil.log_beside", "--follow", str(d)], input=b"", cwd=REPO,
                       env=clean_env(), capture_output=True, timeout=120)
    assert p.returncode == 1, p.stderr
    assert {n: (d / n).read_bytes() for n in want} == want
    assert not (d / "telemetry.mcap").exists() and _leftovers(d) == []


def test_no_logs_beside_a_real_time_flight_a_short_one_or_on_one_cpu(tmp_path, monkeypatch):
    from heli_hil.config import load_config
    from heli_hil.log_beside import follower_for
    cfg = load_config(write_config(tmp_path, duration=1.0), log_dir=str(tmp_path / "l"))
    (tmp_path / "l").mkdir()
    for name in ("telemetry.csv", "timing.csv"):
        rows_path(tmp_path / "l" / name).write_bytes(b"")
    monkeypatch.setattr("heli_hil.log_beside.FOLLOW_MIN_ROWS", 500)
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    cfg.duration_s = 0.4
    assert follower_for(cfg, tmp_path / "l") is None             # a short flight: its own writers
    cfg.duration_s = 1.0
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0})
    assert follower_for(cfg, tmp_path / "l") is None             # one CPU: nothing beside the loop
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    cfg.clock = "realtime"
    assert follower_for(cfg, tmp_path / "l") is None             # real time: nothing beside it, as ever
    cfg.clock = "lockstep"
    for mcap in (True, False):                                   # lockstep, long enough, two CPUs: beside it
        cfg.mcap = mcap
        f = follower_for(cfg, tmp_path / "l")
        assert f is not None and f.mcap is mcap
        f.abandon()
    off = load_config(write_config(tmp_path, duration=1.0, extra="[log]\nbeside = false\n"),
                      log_dir=str(tmp_path / "l"))
    assert off.log_beside is False and follower_for(off, tmp_path / "l") is None   # [log] beside = false


def test_compare_and_sweep_runs_keep_their_logs_in_their_own_process(tmp_path):
    """Their workers fill the CPUs: a child a run formatting its logs would compete with the next run."""
    from heli_hil.compare.runs import load_job_config, plan
    jobs = plan(["paper-attitude"], ["quanser"], ["adrc"], tmp_path / "out")
    assert jobs and all(load_job_config(j).log_beside is False for j in jobs)


def test_the_child_follows_a_relative_log_dir_from_any_working_directory(tmp_path, monkeypatch):
    seen = _beside(monkeypatch)
    cfg = write_config(tmp_path, duration=2.0)
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(cfg), "--log-dir", "rel/l"]) == 0
    assert seen == [True]
    assert len(_rows(tmp_path / "rel" / "l" / "telemetry.csv")) == 1000
    assert (tmp_path / "rel" / "l" / "telemetry.mcap").exists()


def _follower_script(d, body: str, start: str) -> dict:
    """``body`` run in a fresh process with ``f = Follower(d)`` made first (forked: the process has one thread;
    "exec": a second thread running), its last line printing a JSON object: that object."""
    thread = ("import threading; ev = threading.Event(); threading.Thread(target=ev.wait, daemon=True).start()\n"
              if start == "exec" else "")
    script = (f"import json, os, signal, sys, time\nfrom pathlib import Path\n{thread}"
              f"from heli_hil.log_beside import Follower\nd = Path({str(d)!r})\nf = Follower(d)\n{body}")
    p = subprocess.run([sys.executable, "-c", script], cwd=REPO, env=clean_env(), capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.splitlines()[-1])


@pytest.mark.parametrize("start", ["fork", "exec"])
def test_the_child_outlives_a_ctrl_c_to_the_flights_group(tmp_path, start):
    """A session of its own and SIGINT ignored, forked or started afresh: the flight handles the signal and
    then finishes it through its pipe."""
    from heli_hil.mcap_log import write_mcap
    cfg = write_config(tmp_path, duration=1.0, extra="[log]\nmcap = false\n")
    d = tmp_path / "l"
    assert main(["run", str(cfg), "--log-dir", str(d)]) == 0
    write_mcap(d, [])
    want = {n: (d / n).read_bytes() for n in ("telemetry.csv", "timing.csv", "telemetry.mcap")}
    (d / "telemetry.mcap").unlink()
    _packed_from_csv(d)
    got = _follower_script(d, """
pid = f._proc.pid
end = time.monotonic() + 30
while os.getsid(pid) != pid and time.monotonic() < end:   # a forked child's setsid: just after the fork
    time.sleep(0.001)
session = os.getsid(pid) == pid and os.getpgid(pid) != os.getpgid(0)
time.sleep(0.5)   # started, past its imports
os.kill(pid, signal.SIGINT)
print(json.dumps({"start": f.start, "session": session, "finished": f.finish([])}))
""", start)
    assert got == {"start": start, "session": True, "finished": True}
    assert {n: (d / n).read_bytes() for n in want} == want


@pytest.mark.parametrize("start", ["fork", "exec"])
def test_a_child_gone_at_once_is_said_with_its_own_error(tmp_path, start):
    """A child that cannot follow (no rows files to read) ends before the flight does: the flight's faults
    find its pipe closed, and the failure it reports is the child's own last line, not the broken pipe."""
    d = tmp_path / "l"
    d.mkdir()
    got = _follower_script(d, """
time.sleep(0.5)
print(json.dumps({"start": f.start, "finished": f.finish([{"t": 0.0, "detail": "x" * 200_000}]),
                  "failure": f.failure}))
""", start)
    assert got["start"] == start and got["finished"] is False
    assert "exit 1" in got["failure"] and "FileNotFoundError" in got["failure"], got["failure"]


def test_a_fork_that_fails_leaves_no_descriptor_and_the_flight_writes_its_logs(tmp_path, monkeypatch):
    """fork() refused (no processes left): the pipes made for the child closed again, and follower_for says
    why in one line (the flight then formats its rows itself, test_a_child_that_cannot_start_...)."""
    from heli_hil import log_beside
    from heli_hil.config import load_config

    def no_fork():
        raise BlockingIOError(11, "Resource temporarily unavailable")
    monkeypatch.setattr(os, "fork", no_fork)
    monkeypatch.setattr(log_beside, "_one_thread", lambda: True)   # forked, whatever this worker's threads
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(log_beside, "FOLLOW_MIN_ROWS", 0)
    cfg = load_config(write_config(tmp_path, duration=1.0), log_dir=str(tmp_path / "l"))
    before = sorted(os.listdir("/proc/self/fd"))
    why = log_beside.follower_for(cfg, tmp_path / "l")
    assert sorted(os.listdir("/proc/self/fd")) == before
    assert isinstance(why, str) and "could not start" in why and "Resource temporarily unavailable" in why


def test_a_flight_whose_parent_ignores_sigchld_still_gets_its_logs_beside_it(tmp_path):
    """SIGCHLD ignored (a parent's setting a process inherits): the kernel reaps the child, its exit status
    is gone; the writer is judged done by what it leaves (its rows files removed), and the logs are whole."""
    from heli_hil.log_beside import FOLLOW_MIN_ROWS
    _two_cpus()
    cfg = write_config(tmp_path, duration=FOLLOW_MIN_ROWS / 500.0)
    d = tmp_path / "l"
    code = ("import signal, sys; signal.signal(signal.SIGCHLD, signal.SIG_IGN); "
            "from heli_hil.cli import main; sys.exit(main(sys.argv[1:]))")
    p = subprocess.run([sys.executable, "-c", code, "run", str(cfg), "--log-dir", str(d)], cwd=REPO,
                       env=clean_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads((d / "summary.json").read_text())
    assert (s["log_writer"], s["log_writer_note"], s["log_writer_start"]) == ("beside", None, "fork"), p.stderr
    assert len(_rows(d / "telemetry.csv")) == len(_rows(d / "timing.csv")) == FOLLOW_MIN_ROWS
    assert len(_read_mcap(d / "telemetry.mcap")["/heli/state"]) == FOLLOW_MIN_ROWS and _leftovers(d) == []


def test_the_child_refuses_a_usage_it_does_not_know(tmp_path):
    p = subprocess.run([sys.executable, "-m", "heli_hil.log_beside", "--follow"], input="", cwd=REPO,
                       env=clean_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.startswith("usage:") and "Traceback" not in p.stderr


def test_a_sigkilled_flight_leaves_its_csvs_to_every_flushed_row_and_nothing_else(tmp_path):
    """A real `heli-hil run` in lockstep, long enough for its logs to go beside it, SIGKILLed mid-flight: its
    child, left with a pipe that ends with nothing in it, formats every row that reached the rows files
    and removes them; the CSVs are whole lines of consecutive ticks (all but the last 50 ms, as the flight's
    own writer leaves them), and there is no telemetry.mcap and no part file."""
    from tests._procs import Child
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one CPU: a flight's logs are written in its own process (nothing beside it)")
    cfg = write_config(tmp_path, duration=600.0)   # 300,000 ticks: minutes even in lockstep
    d = tmp_path / "l"
    run = Child([sys.executable, "-m", "heli_hil", "run", str(cfg), "--log-dir", str(d)])
    try:
        end = time.monotonic() + 60
        while not (rows_path(d / "telemetry.csv").exists() and rows_path(d / "telemetry.csv").stat().st_size
                   > 8 * len(TELEMETRY_COLUMNS) * 2000):
            assert time.monotonic() < end and run.proc.poll() is None, run.stderr_text()[-2000:]
            time.sleep(0.02)
        kept = {n: tmp_path / f"{n}.kept" for n in ("telemetry.csv", "timing.csv")}
        for n, link in kept.items():   # the rows files by another name: what reached them, after the child
            os.link(rows_path(d / n), link)
    finally:
        run.proc.kill()
        run.proc.wait(timeout=10)
    end = time.monotonic() + 60
    while rows_path(d / "telemetry.csv").exists() or rows_path(d / "timing.csv").exists():
        assert time.monotonic() < end, "the child did not finish the CSVs"
        time.sleep(0.02)
    for name, columns in (("telemetry.csv", TELEMETRY_COLUMNS), ("timing.csv", TIMING_COLUMNS)):
        flushed = kept[name].stat().st_size // (8 * len(columns))
        assert (d / name).read_text().endswith("\n") and len(_rows(d / name)) == flushed >= 2000
    assert [int(r["tick"]) for r in _rows(d / "timing.csv")] == list(range(len(_rows(d / "timing.csv"))))
    tel = _rows(d / "telemetry.csv")
    t = [float(r["t"]) for r in tel]
    assert all(b > a for a, b in zip(t, t[1:]))
    assert not (d / "telemetry.mcap").exists() and _leftovers(d) == []


def test_a_short_write_then_a_full_disk_loses_no_row_and_repeats_none(tmp_path):
    """The rows file takes part of a block, then refuses (ENOSPC): the part stays written, the rest is what
    the next flush writes, so the file holds each row once, in order."""
    import errno

    class Refusing:
        def __init__(self, fh):
            self.fh, self.calls = fh, 0
            self.closed = False

        def write(self, view):
            self.calls += 1
            if self.calls == 1:
                return self.fh.write(bytes(view[:13]))   # a short write, mid-record
            if self.calls == 2:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.fh.write(view)

        def close(self):
            self.closed = True
            self.fh.close()
    p = tmp_path / "x.csv"
    log = TimingLog(p, 100.0, binary=True)
    log._fh.close()
    log._fh = Refusing(open(rows_path(p), "wb", buffering=0))
    for k in range(3):
        log.row(k, 0, 0, 0, 0, 0)
    with pytest.raises(OSError):
        log.flush_due()
    log.close()
    assert [r[0] for r in struct.iter_unpack("<%dd" % len(TIMING_COLUMNS), rows_path(p).read_bytes())] == [0, 1, 2]


def test_the_flight_finishes_a_csv_after_the_whole_lines_the_child_wrote(tmp_path):
    """format_now keeps the lines there (a partial last one cut), formats the rows after them: the CSV the
    text writer gives, whether the child wrote none, some or all of it, or left a CSV without its header."""
    rows = [(k, 0.5 * k, -0.0, 1e-7 * k, 3.0, k % 2) for k in range(20)]
    TimingLog(tmp_path / "want.csv", 100.0)
    want_log = TimingLog(tmp_path / "want.csv", 100.0)
    for r in rows:
        want_log.row(r[0], r[1] / 1e6, r[2] / 1e6, r[3] / 1e6, r[4] / 1e6, r[5])
    want_log.close()
    want = (tmp_path / "want.csv").read_bytes()
    lines = want.split(b"\n")
    for kept in (b"", want[:len(lines[0]) + 1], b"\n".join(lines[:5]) + b"\n" + lines[5][:4], want, b"junk"):
        p = tmp_path / "x.csv"
        log = TimingLog(p, 100.0, binary=True)
        for r in rows:
            log.row(r[0], r[1] / 1e6, r[2] / 1e6, r[3] / 1e6, r[4] / 1e6, r[5])
        log.close()
        p.write_bytes(kept)
        log.format_now()
        assert p.read_bytes() == want and not rows_path(p).exists(), kept


def test_a_full_disk_beside_the_flight_is_a_log_io_fault_and_keeps_what_was_written(tmp_path, monkeypatch):
    """The rows file refuses its tenth block (ENOSPC): the flight stops on log_io as its own writer does,
    and the CSVs hold every row the rows files took, nothing left behind."""
    import errno
    from heli_hil import telemetry as tel
    _beside(monkeypatch)
    real = tel.CsvLog._flush_packed
    calls = {"n": 0}

    def flush(self):
        if self._off:
            calls["n"] += 1
            if calls["n"] > 10:
                raise OSError(errno.ENOSPC, "No space left on device")
        real(self)
    monkeypatch.setattr(tel.CsvLog, "_flush_packed", flush)
    cfg = write_config(tmp_path, duration=4.0)
    d = tmp_path / "l"
    assert main(["run", str(cfg), "--log-dir", str(d)]) == 1
    s = json.loads((d / "summary.json").read_text())
    assert [f["kind"] for f in s["faults"]] == ["log_io"] and "No space left" in s["faults"][0]["detail"]
    assert s["log_writer"] == "beside"
    n_tel, n_tim = len(_rows(d / "telemetry.csv")), len(_rows(d / "timing.csv"))
    assert 0 < n_tel < 2000 and 0 < n_tim < 2000 and _leftovers(d) == []
    assert [int(r["tick"]) for r in _rows(d / "timing.csv")] == list(range(n_tim))


def test_the_child_removes_only_the_rows_file_it_followed(tmp_path):
    """A later flight in the same directory has rows files of its own under the same names (the child holds
    the one it follows open, so that file's inode is not a new file's)."""
    from heli_hil.log_beside import _unlink_if
    p = tmp_path / ".telemetry.csv.rows"
    p.write_bytes(b"old")
    held = open(p, "rb")
    ino = os.fstat(held.fileno()).st_ino
    p.unlink()
    p.write_bytes(b"new")
    _unlink_if(p, ino)
    held.close()
    assert p.read_bytes() == b"new"
    _unlink_if(p, os.stat(p).st_ino)
    assert not p.exists()
