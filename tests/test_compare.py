"""``heli-hil compare`` as a user runs it: its own process, real runs, what it writes and its exit codes."""
from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests._procs import REPO, clean_env
from tests._runs import summary

DURATION = "14"   # s: the steps at 10 s; the elevation disturbance from 15 s is cut


def _compare(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "heli_hil", "compare", *args], cwd=REPO, env=clean_env(),
                          capture_output=True, text=True, timeout=timeout)


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "heli_hil", "run", *args], cwd=REPO, env=clean_env(),
                          capture_output=True, text=True, timeout=120)


def test_compare_writes_everything_and_its_numbers_are_those_of_single_runs(tmp_path):
    out = tmp_path / "cmp"
    p = _compare("--experiment", "paper-attitude", "--experiment", "paper-travel", "--rig", "quanser",
                 "--controller", "adrc", "--controller", "pid", "--duration", DURATION, "--jobs", "2",
                 "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "4 runs (0 failed)" in p.stdout
    doc = json.loads((out / "comparison.json").read_text())
    assert {r["job"]["key"] for r in doc["runs"]} == {f"quanser/{e}/{c}" for e in ("paper-attitude", "paper-travel")
                                                      for c in ("adrc", "pid")}
    assert doc["paper_table4"]["BSC"]["elevation"]["ise"] == 20.83 and "error" in doc["definitions"]
    md = (out / "comparison.md").read_text()
    assert "Table 4" in md and "Findings" in md and "| adrc |" in md
    figs = out / "figures"
    for exp in ("paper-attitude", "paper-travel"):
        for name in ("adrc", "pid", "voltages"):
            assert (figs / "quanser" / exp / f"{name}.png").stat().st_size > 10_000
    assert (figs / "quanser" / "paper-attitude" / "overlay-elevation.png").is_file()
    assert (figs / "quanser" / "paper-travel" / "overlay-travel.png").is_file()
    assert (figs / "fig04-disturbance.png").is_file()
    # every figure the markdown names exists
    for link in re.findall(r"\]\((figures/[^)]+)\)", md):
        assert (out / link).is_file(), link
    # the same configs flown one by one by `heli-hil run` give the same numbers (lockstep is deterministic)
    for r in doc["runs"]:
        j = r["job"]
        one = tmp_path / "single" / j["key"].replace("/", "-")
        q = _run(j["config_path"], "--rig", j["rig_path"], "--scenario", j["experiment_path"],
                 "--duration", DURATION, "--log-dir", str(one))
        assert q.returncode == 0, q.stderr
        assert summary(one)["tracking"] == r["summary"]["tracking"], j["key"]


def test_a_sign_flipped_controller_is_reported_failed_and_compare_exits_1(tmp_path):
    # The fixture: the shipped ADRC config with the elevation encoder's sign flipped (a wiring mistake),
    # so the loop feeds back the wrong way.
    text = (REPO / "configs" / "adrc.toml").read_text()
    flipped = text.replace("elevation_sign = -1", "elevation_sign = 1")
    assert flipped != text
    cfg = tmp_path / "adrc-flipped.toml"
    cfg.write_text(flipped)
    out = tmp_path / "cmp"
    p = _compare("--experiment", "paper-attitude", "--rig", "quanser", "--controller", "adrc",
                 "--controller", str(cfg), "--duration", DURATION, "--out", str(out))
    assert p.returncode == 1, p.stderr
    doc = json.loads((out / "comparison.json").read_text())
    runs = {r["job"]["controller"]: r for r in doc["runs"]}
    assert runs["adrc"]["failed"] == []
    assert runs["adrc-flipped"]["failed"], runs["adrc-flipped"]
    md = (out / "comparison.md").read_text()
    assert re.search(r"\| adrc-flipped \|[^\n]*\*\*FAILED\*\*", md)      # a marked row, not dropped
    assert "FAILED quanser/paper-attitude/adrc-flipped" in p.stderr
    assert (out / "figures" / "quanser" / "paper-attitude" / "adrc-flipped.png").is_file()


@pytest.mark.parametrize("args,what", [
    (["--experiment", "no-such-experiment"], "--experiment"),
    (["--controller", "no-such-controller"], "--controller"),
    (["--rig", "/nonexistent/rig.toml"], "--rig"),
    (["--jobs", "0"], "--jobs"),
    (["--duration", "1e9"], "at most 3600 s"),   # (taken: it filled the disk at gigabytes a minute)
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, what):
    p = _compare(*args, "--out", str(tmp_path / "o"))
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and what in lines[0] and "Traceback" not in p.stderr
    assert not (tmp_path / "o").exists()


def test_an_unwritable_out_is_exit_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    p = _compare("--out", str(blocker / "sub"))
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "--out" in p.stderr


def test_the_linear_rig_starts_at_its_linearisation_point_and_the_host_reads_the_true_elevation(tmp_path):
    # A model without end stops powers on level (the paper simulates from the linearisation point);
    # the host's encoder zero must be that, not the real rig's table at -27.5 deg, or every flight on
    # `paper-linear` flies 27.5 deg above where the host believes (and hits the rig's top stop).
    from tests._runs import rig_log, telemetry
    q = _run(str(REPO / "configs" / "adrc.toml"), "--rig", "quanser-linear", "--scenario", "paper-attitude",
             "--duration", "8", "--log-dir", str(tmp_path / "l"))
    assert q.returncode == 0, q.stderr
    truth = rig_log(tmp_path / "l")
    assert truth[0]["elevation"] == 0.0
    host = telemetry(tmp_path / "l")
    t_end = host[-1]["t"]
    true_end = [r for r in truth if r["armed"]][-1]["elevation"]
    assert abs(host[-1]["elevation"] - true_end) < 2e-3, (t_end, host[-1]["elevation"], true_end)  # ~1 count


def test_a_controller_that_does_not_hold_its_reference_is_failed_and_compare_exits_1(tmp_path):
    # The fixture: the shipped PID with a tenth of its elevation gain and no integral action: it flies
    # (no fault) but settles far from the 0.2 rad step, which "held" (over the last second, within 10 %
    # of the step + 0.01 rad, judged 5 s after the last input change) must catch.
    text = (REPO / "configs" / "pid.toml").read_text()
    weak = re.sub(r"(?m)^elevation_kp = .*$", "elevation_kp = 9.0", text)
    weak = re.sub(r"(?m)^elevation_ki = .*$", "elevation_ki = 0.0", weak)
    assert weak != text
    cfg = tmp_path / "pid-weak.toml"
    cfg.write_text(weak)
    out = tmp_path / "cmp"
    p = _compare("--experiment", "paper-attitude", "--rig", "quanser-linear", "--controller", str(cfg),
                 "--controller", "pid", "--duration", "16", "--out", str(out))
    assert p.returncode == 1, p.stderr
    runs = {r["job"]["controller"]: r for r in json.loads((out / "comparison.json").read_text())["runs"]}
    assert runs["pid"]["failed"] == [] and runs["pid"]["held"]["elevation"]["held"] is True
    weak_run = runs["pid-weak"]
    assert weak_run["summary"]["faults"] == [] and weak_run["held"]["elevation"]["held"] is False
    assert any("elevation not held" in f for f in weak_run["failed"])
    assert re.search(r"\| pid-weak \|[^\n]*\*\*FAILED\*\*: elevation not held", (out / "comparison.md").read_text())


def test_a_run_too_short_to_judge_is_said_flown_not_judged_not_ok(tmp_path):
    """11 s of paper-attitude: its input last changes 1 s before the end, so whether it holds cannot be
    said; the progress line says so (it said "ok", of a beam that could have been on the table)."""
    p = _compare("--experiment", "paper-attitude", "--rig", "quanser", "--controller", "adrc", "--duration", "11",
                 "--out", str(tmp_path / "o"))
    assert p.returncode == 0, p.stderr
    assert "quanser/paper-attitude/adrc: flown, not judged (the input last changed 1.0 s before the end)" in p.stdout


def test_a_hold_is_reported_only_when_nothing_changes_in_the_last_10_s_and_is_the_telemetry_std(tmp_path):
    """40 s of paper-attitude: its inputs step at 10 s and its last disturbance ends at 23 s, so 30-40 s is a
    hold, whose voltage standard deviations are the telemetry's own; cut to 30 s, the last 10 s hold the
    pitch pulse's end (23 s) and there is no hold to report."""
    import numpy as np

    from tests._runs import telemetry
    for duration, held in (("40", True), ("30", False)):
        out = tmp_path / duration
        p = _compare("--experiment", "paper-attitude", "--rig", "quanser", "--controller", "adrc",
                     "--duration", duration, "--out", str(out))
        assert p.returncode == 0, p.stderr
        run = json.loads((out / "comparison.json").read_text())["runs"][0]
        hold = run["voltages"]["hold"]
        md = (out / "comparison.md").read_text()
        if not held:
            assert hold is None and "Hold:" not in md
            continue
        period = 1.0 / run["summary"]["rate_hz"]        # the last tick is within a period of the end
        assert 40.0 - period - 1e-9 <= hold["to_s"] <= 40.0 and hold["from_s"] == pytest.approx(hold["to_s"] - 10.0)
        rows = [r for r in telemetry(Path(run["job"]["log_dir"])) if r["t"] >= hold["from_s"]]
        vf, vb = np.array([r["v_front"] for r in rows]), np.array([r["v_back"] for r in rows])
        assert hold["sum_std_v"] == pytest.approx(float(np.std(vf + vb)), rel=1e-9)
        assert hold["diff_std_v"] == pytest.approx(float(np.std(vf - vb)), rel=1e-9)
        assert f"| adrc | {hold['sum_std_v']:.3g} | {hold['diff_std_v']:.3g} | ok |" in md


def test_a_rerun_into_the_same_out_leaves_none_of_the_earlier_comparison_and_a_foreign_directory_is_refused(
        tmp_path):
    """One directory, one comparison (heli_hil.output_dir): the earlier one's runs and figures that this one
    does not make are gone, so its report links nothing stale; a directory holding other files is refused,
    untouched."""
    out = tmp_path / "cmp"
    common = ("--experiment", "paper-attitude", "--rig", "quanser", "--duration", DURATION, "--out", str(out))
    assert _compare("--controller", "adrc", "--controller", "pid", *common).returncode == 0
    assert (out / "runs" / "quanser" / "paper-attitude" / "pid").is_dir()
    assert _compare("--controller", "adrc", *common).returncode == 0
    assert sorted(p.name for p in (out / "runs" / "quanser" / "paper-attitude").iterdir()) == ["adrc"]
    assert not (out / "figures" / "quanser" / "paper-attitude" / "pid.png").exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("x")
    p = _compare("--controller", "adrc", "--experiment", "paper-attitude", "--rig", "quanser", "--out", str(mine))
    assert p.returncode == 2 and "holds other files than a compare's" in p.stderr
    assert [q.name for q in mine.iterdir()] == ["thesis.tex"]


@pytest.mark.parametrize("sig,to", [("SIGINT", "group"), ("SIGINT", "group twice"), ("SIGTERM", "parent")],
                         ids=["ctrl-c", "ctrl-c-twice", "sigterm"])
def test_an_interrupted_comparison_stops_at_once_flies_nothing_more_and_writes_no_report(tmp_path, sig, to):
    """Ctrl-C (SIGINT to the terminal's process group) or a batch system's SIGTERM to compare alone, while its
    second run flies: that run stops (a safe stop, its summary written), the runs queued behind it are not
    flown, no comparison.md/json is written, exit 130.  (Before: the queued runs flew to their end, their
    logs and figures written, and then "nothing written".)"""
    import os
    import signal
    out = tmp_path / "cmp"
    p = subprocess.Popen([sys.executable, "-m", "heli_hil", "compare", "--experiment", "paper-attitude",
                          "--rig", "quanser", "--controller", "adrc", "--controller", "fuzzy", "--controller", "lqr",
                          "--controller", "pid", "--duration", "600", "--jobs", "1", "--out", str(out)],
                         cwd=REPO, env=clean_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        for line in p.stdout:      # (a lockstep flight of 600 s takes seconds: the next one is flying)
            if line.startswith("quanser/paper-attitude/adrc: ok"):
                break
        if to.startswith("group"):
            os.killpg(p.pid, getattr(signal, sig))
            if to.endswith("twice"):   # impatient: again while the workers are being stopped
                time.sleep(0.02)
                p.send_signal(signal.SIGINT)
        else:
            p.send_signal(getattr(signal, sig))
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == (f"heli-hil compare: interrupted; no comparison written (1 of 4 runs had "
                                            f"finished; what was flown is in {out / 'runs'})")
    assert not (out / "comparison.json").exists() and not (out / "comparison.md").exists()
    runs = out / "runs" / "quanser" / "paper-attitude"
    assert summary(runs / "adrc")["exit_reason"] == "duration"
    # (Ctrl-C reaches the worker too, and the comparison then sends it SIGTERM: whichever its flight took first)
    assert summary(runs / "fuzzy")["exit_reason"] in {f"stopped by {sig}", "stopped by SIGTERM"}
    assert not (runs / "lqr").exists() and not (runs / "pid").exists()
