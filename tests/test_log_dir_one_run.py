"""A log directory holds one run's files (heli_hil.run_files): a run into a directory with an earlier run
removes the earlier run's files it does not write itself, and nothing else; a bus that cannot be opened
leaves the earlier run as it was.  Real flights through ``heli-hil run``'s own entry point, real buses."""
from __future__ import annotations

import hashlib
import json
import tempfile

import pytest
from mcap.reader import make_reader

from heli_hil.cli import main
from heli_hil.run_files import run_files
from tests._runs import summary, write_config


def _earlier_run(tmp_path, log):
    """A real 1 s flight in ``log``, its plot, and what an earlier flight with other settings left there:
    the control channel's events.csv (one applied request) and a CAN log; with a user's own file and
    directory beside them."""
    cfg = write_config(tmp_path, duration=1.0, name="earlier.toml")
    assert main(["run", str(cfg), "--log-dir", str(log)]) == 0
    assert main(["plot", str(log)]) == 0
    (log / "events.csv").write_text("t,tick,request,outcome,detail\n0.500000,250,set_reference elevation=0.3,"
                                    "applied,\n")
    (log / "frames.blf").write_bytes(b"LOGG earlier")
    (log / "notes.txt").write_text("the lab's notes")
    (log / "extra").mkdir()
    (log / "extra" / "keep.csv").write_text("1\n")


def _digests(log):
    return {p.relative_to(log): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(log.rglob("*"))
            if p.is_file()}


def _logs_line(out: str) -> str:
    return next(ln for ln in out.splitlines() if ln.startswith("  logs: "))


def _topics(path):
    with open(path, "rb") as fh:
        return {ch.topic for _, ch, _ in make_reader(fh).iter_messages()}


def test_a_run_removes_the_earlier_runs_files_it_does_not_write_and_nothing_else(tmp_path, capsys):
    log = tmp_path / "l"
    _earlier_run(tmp_path, log)
    capsys.readouterr()
    cfg = write_config(tmp_path, duration=1.0)
    assert main(["run", str(cfg), "--log-dir", str(log)]) == 0
    out = capsys.readouterr().out
    assert not (log / "events.csv").exists()          # else plot and telemetry.mcap show its request
    assert "/heli/events" not in _topics(log / "telemetry.mcap")
    assert not (log / "frames.blf").exists() and not (log / "plot.png").exists()
    assert (log / "notes.txt").read_text() == "the lab's notes" and (log / "extra" / "keep.csv").is_file()
    names = run_files(log)
    assert names == ["summary.json", "telemetry.csv", "timing.csv", "telemetry.mcap", "rig_log.csv",
                     "rig_rx.csv", "rig_summary.json"]
    assert _logs_line(out) == (f"  logs: {log}/ summary.json, telemetry.csv, timing.csv, telemetry.mcap, "
                               f"rig_log.csv, rig_rx.csv, rig_summary.json (the embedded rig's)")
    # with telemetry.mcap off, the earlier one does not stand for this flight either
    off = write_config(tmp_path, duration=1.0, name="off.toml", extra="[log]\nmcap = false\n")
    assert main(["run", str(off), "--log-dir", str(log)]) == 0
    assert not (log / "telemetry.mcap").exists()
    assert "telemetry.mcap" not in _logs_line(capsys.readouterr().out)


def test_a_bus_that_opens_replaces_the_earlier_run_even_when_no_rig_answers(tmp_path, capsys):
    """python-can's virtual bus with no rig on it: the bus opens, the run is this one (the embedded rig's
    files of the earlier flight on sim gone), and its summary says the rig never armed."""
    log = tmp_path / "l"
    _earlier_run(tmp_path, log)
    capsys.readouterr()
    cfg = write_config(tmp_path, duration=1.0, extra="[safety]\narm_timeout_s = 0.3\n[bus]\ncan_log = \"asc\"\n")
    assert main(["run", str(cfg), "--bus", "can:virtual:one-run-test", "--disturbances-on", "none",
                 "--log-dir", str(log)]) == 1
    out = capsys.readouterr().out
    s = summary(log)
    assert s["bus"] == "can:virtual:one-run-test" and s["timing"]["ticks"] == 0
    assert [f["phase"] for f in s["faults"]] == ["arming"]
    for name in ("rig_log.csv", "rig_rx.csv", "rig_summary.json", "events.csv", "frames.blf", "plot.png"):
        assert not (log / name).exists(), name
    assert (log / "frames.asc").is_file() and (log / "notes.txt").is_file()
    assert _logs_line(out).startswith(f"  logs: {log}/ summary.json, telemetry.csv, timing.csv")
    assert "rig_log.csv" not in _logs_line(out) and "frames.asc" in _logs_line(out)


@pytest.mark.parametrize("bus,extra", [("serial:/dev/heli-hil-no-such-port", []), ("can:socketcan:nosuchcan0", []),
                                       ("serial:/dev/heli-hil-no-such-port", ["--operate"])],
                         ids=["serial", "socketcan", "serial-operate"])
def test_a_bus_that_cannot_be_opened_leaves_the_earlier_run_as_it_was(tmp_path, monkeypatch, capsys, bus, extra):
    """Nothing changed nor added: no CAN log made before the bus opened, no events.csv of the control
    channel (up before the bus), and its socket gone with it."""
    log = tmp_path / "l"
    _earlier_run(tmp_path, log)
    before = _digests(log)
    capsys.readouterr()
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", None)
    cfg = write_config(tmp_path, duration=1.0)
    assert main(["run", str(cfg), "--bus", bus, "--disturbances-on", "none", "--log-dir", str(log), *extra]) == 1
    out, err = capsys.readouterr()
    assert _digests(log) == before                      # byte for byte, and no file added (no frames.asc)
    assert sorted(p.name for p in log.iterdir() if p.name.startswith(".") or p.suffix == ".sock") == []
    assert _logs_line(out) == f"  logs: none written: {log} holds an earlier run, left as it was"
    alt = list((tmp_path / "tmp").glob("heli-hil-summary-l-*.json"))
    assert len(alt) == 1 and f"written to {alt[0]} instead" in err and "the bus could not be opened" in err
    s = json.loads(alt[0].read_text())
    assert s["bus"] == bus and [(f["phase"], f["kind"]) for f in s["faults"]] == [("setup", "transport")]


def test_a_bus_that_cannot_be_opened_writes_its_summary_into_a_directory_without_a_run(tmp_path, capsys):
    """The contract: summary.json whatever happens.  Only an earlier run's summary.json or telemetry.csv
    makes a run: a user's own files in the directory (a plot.png among them) neither keep the summary out
    nor are removed."""
    log = tmp_path / "l"
    log.mkdir()
    (log / "notes.txt").write_text("mine")
    (log / "plot.png").write_bytes(b"the user's own picture")
    cfg = write_config(tmp_path, duration=1.0)
    assert main(["run", str(cfg), "--bus", "serial:/dev/heli-hil-no-such-port", "--disturbances-on", "none",
                 "--log-dir", str(log)]) == 1
    out = capsys.readouterr().out
    assert [f["kind"] for f in summary(log)["faults"]] == ["transport"]
    assert sorted(p.name for p in log.iterdir()) == ["notes.txt", "plot.png", "summary.json"]
    assert (log / "plot.png").read_bytes() == b"the user's own picture"
    assert _logs_line(out) == f"  logs: {log}/ summary.json"     # (the run's files: not the user's)
    assert "  plot: " not in out                        # nothing flown to draw
    # an attempt's summary alone is no run to keep: the next failed attempt's replaces it, there
    first = (log / "summary.json").read_bytes()
    assert main(["run", str(cfg), "--bus", "serial:/dev/heli-hil-no-such-port-2", "--disturbances-on", "none",
                 "--log-dir", str(log)]) == 1
    assert (log / "summary.json").read_bytes() != first
    assert summary(log)["bus"] == "serial:/dev/heli-hil-no-such-port-2"
    assert (log / "plot.png").read_bytes() == b"the user's own picture"   # (still no run here: not cleared)
    capsys.readouterr()
    # and a flight there leaves them too
    assert main(["run", str(cfg), "--log-dir", str(log)]) == 0
    assert (log / "notes.txt").read_text() == "mine"


def test_a_run_into_a_directory_another_flight_is_writing_to_is_refused_and_touches_nothing(tmp_path, capsys):
    """A flight flying (lockstep, held at its control socket's requests: ``heli-hil run --operate`` in
    another process); a second run into its directory: exit 2, one line, before it touches anything; the
    first flight then ends whole, every tick it flew in its telemetry.csv."""
    from tests._operate import _ask, _fly, _until
    host, sock, log = _fly(tmp_path / "first", "adrc")
    try:
        _until(sock, 1.0, host)
        cfg = write_config(tmp_path, duration=1.0)
        assert main(["run", str(cfg), "--log-dir", str(log)]) == 2
        out, err = capsys.readouterr()
        assert out == "" and err.splitlines() == [
            f"heli-hil: log directory {str(log)!r}: another flight is writing to it (its logs would be lost "
            f"under it): give this one another --log-dir, or wait for it to end"]
        assert (log / "events.csv").is_file() and (log / "rig_log.csv").is_file()
        assert _ask(sock, "stop")["ok"]
        assert host.proc.wait(timeout=60) == 0
    finally:
        host.terminate()
    s = summary(log)
    assert s["exit_reason"] == "stopped by heli-hil ctl stop" and s["timing"]["ticks"] > 500
    with open(log / "telemetry.csv") as fh:
        assert sum(1 for _ in fh) == 1 + s["timing"]["ticks"]


def test_a_rig_process_sharing_the_directory_keeps_its_files_and_a_second_rig_is_refused(tmp_path):
    """heli-rig on a pty writing its logs into the directory the host flies into (a lab's one folder per
    experiment): the host's run clears an earlier sim run's files but not the live rig's (it holds its
    rig_log.csv), and a second rig into the same directory is refused, exit 2, before touching it."""
    import subprocess
    import sys
    from tests._procs import Child, clean_env
    from tests._runs import REPO
    log = tmp_path / "l"
    _earlier_run(tmp_path, log)
    rig = Child([sys.executable, "-m", "firmware_sim", "--bus", "serial:pty", "--log-dir", str(log)])
    try:
        port = rig.wait_for_line("serial port", timeout=20).split()[-1]
        rig.wait_for_line("ready", timeout=20)
        second = subprocess.run([sys.executable, "-m", "firmware_sim", "--bus", "serial:pty", "--log-dir", str(log),
                                 "--duration", "1"], cwd=REPO, env=clean_env(), capture_output=True, text=True,
                                timeout=60)
        assert second.returncode == 2 and second.stderr.strip().splitlines()[-1] == (
            f"heli-rig: --log-dir {log}: cannot write: another rig is writing its logs there "
            f"(rig_log.csv is held)"), second.stderr
        cfg = write_config(tmp_path, duration=1.0, extra="[safety]\nstale_ticks = 500\n", name="pty.toml")
        host = subprocess.run([sys.executable, "-m", "heli_hil", "run", str(cfg), "--bus", f"serial:{port}",
                               "--disturbances-on", "none", "--log-dir", str(log)], cwd=REPO, env=clean_env(),
                              capture_output=True, text=True, timeout=120)
        assert summary(log)["bus"] == f"serial:{port}", host.stderr   # this run's (whatever the machine made of it)
        assert not (log / "events.csv").exists() and not (log / "plot.png").exists()   # the earlier run's: gone
        assert "rig_log.csv" not in _logs_line(host.stdout)            # not this run's to list
        rows_before = (log / "rig_log.csv").stat().st_size
    finally:
        rig.terminate()
    assert (log / "rig_log.csv").stat().st_size >= rows_before > 0     # the rig's, kept and written to its end
    assert json.loads((log / "rig_summary.json").read_text())["armed"] is False
