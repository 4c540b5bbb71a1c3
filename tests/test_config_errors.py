"""Bad configurations: each gives one line on stderr naming file/key and the problem, exit 2, no traceback."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from heli_hil.cli import main
from tests._procs import REPO, clean_env

RIG = REPO / "configs" / "rigs" / "quanser.toml"
SCEN = REPO / "configs" / "scenarios" / "paper.toml"

BASE = f"""
[controller]
name = "adrc"

[rig]
config = "{RIG}"

[scenario]
file = "{SCEN}"

[loop]
rate_hz = 500.0
"""


def _write(tmp_path: Path, text: str, name: str = "run.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# (case id, config text or a callable(tmp_path) -> argv, what the one line must mention)
CASES = [
    ("unknown-table", BASE + "[fly]\nspeed = 1\n", "[fly]"),
    ("no-controller", BASE.replace('[controller]\nname = "adrc"\n', ""), "[controller]"),
    ("controller-no-name", BASE.replace('name = "adrc"', 'case = "wide"'), "name"),
    ("controller-unknown", BASE.replace('"adrc"', '"mpc"'), "mpc"),
    ("controller-unknown-key", BASE.replace('name = "adrc"', 'name = "adrc"\nbandwith = 3.0'), "bandwith"),
    ("fuzzy-bad-case", BASE.replace('name = "adrc"', 'name = "fuzzy"\ncase = "medium"'), "case"),
    ("rate-not-number", BASE.replace("rate_hz = 500.0", 'rate_hz = "fast"'), "rate_hz"),
    ("rate-too-low", BASE.replace("rate_hz = 500.0", "rate_hz = 5.0"), "rate_hz"),
    ("clock-unknown", BASE + 'clock = "warp"\n', "clock"),
    ("loop-unknown-key", BASE + "priorty = 80\n", "priorty"),
    ("priority-range", BASE + "priority = 120\n", "priority"),
    ("bus-bad-spec", BASE + '[bus]\nspec = "usb:foo"\n', "usb:foo"),
    ("bus-can-log-format", BASE + '[bus]\ncan_log = "mp4"\n', "can_log"),
    ("rig-missing-file", BASE.replace(str(RIG), "/nonexistent/rig.toml"), "/nonexistent/rig.toml"),
    ("no-scenario", BASE.replace(f'[scenario]\nfile = "{SCEN}"\n', ""), "[scenario]"),
    ("scenario-missing-file", BASE.replace(str(SCEN), "/nonexistent/s.toml"), "/nonexistent/s.toml"),
    ("scenario-negative-duration", BASE.replace(f'[scenario]\nfile = "{SCEN}"\n',
                                                '[scenario]\nduration_s = -1.0\n'), "duration_s"),
    ("scenario-bad-segment-kind", BASE.replace(f'[scenario]\nfile = "{SCEN}"\n',
                                               '[scenario]\nduration_s = 5.0\n[[scenario.elevation]]\n'
                                               'kind = "triangle"\nvalue = 0.1\n'), "triangle"),
    ("scenario-end-before-start", BASE.replace(f'[scenario]\nfile = "{SCEN}"\n',
                                               '[scenario]\nduration_s = 5.0\n[[scenario.pitch]]\n'
                                               'kind = "step"\nstart = 3.0\nend = 1.0\nvalue = 0.1\n'), "end"),
    ("scenario-both-units", BASE.replace(f'[scenario]\nfile = "{SCEN}"\n',
                                         '[scenario]\nduration_s = 5.0\n[[scenario.pitch]]\n'
                                         'kind = "step"\nvalue = 0.1\nvalue_deg = 5.0\n'), "value"),
    ("scenario-bad-disturbance", BASE.replace(f'[scenario]\nfile = "{SCEN}"\n',
                                              '[scenario]\nduration_s = 5.0\n[[scenario.disturbances]]\n'
                                              'axis = "yaw"\nkind = "step"\namplitude = 0.1\n'), "axis"),
    ("safety-vmax-over-amplifier", BASE + "[safety]\nv_max = 30.0\n", "v_max"),
    ("safety-elevation-order", BASE + "[safety]\nelevation_min_deg = 10.0\nelevation_max_deg = 5.0\n",
     "elevation_min_deg"),
    ("safety-stale-zero", BASE + "[safety]\nstale_ticks = 0\n", "stale_ticks"),
    ("operate-unknown-key", BASE + "[operate]\nenable = true\n", "[operate] enable"),
    ("operate-not-a-bool", BASE + "[operate]\nenabled = 1\n", "[operate] enabled"),
    ("safety-missed-share-zero", BASE + "[safety]\nmax_missed_share = 0.0\n", "max_missed_share"),
    ("safety-missed-share-over-one", BASE + "[safety]\nmax_missed_share = 1.5\n", "max_missed_share"),
    ("safety-missed-window-text", BASE + "[safety]\nmissed_window_s = \"1s\"\n", "missed_window_s"),
    ("calibration-sign", BASE + "[calibration]\nelevation_sign = 2\n", "elevation_sign"),
    ("estimator-negative-cutoff", BASE + "[estimator]\nrate_filter_hz = -1.0\n", "rate_filter_hz"),
    ("not-toml", "[controller\nname = adrc\n", "TOML"),
    ("lockstep-on-can", BASE + 'clock = "lockstep"\n[bus]\nspec = "can:virtual:x"\n', '[loop] clock = "lockstep"'),
    ("rig-file-a-directory", BASE.replace(str(RIG), str(RIG.parent)), "is a directory"),
    ("serial-baud-beyond-range", BASE + '[bus]\nspec = "serial:/dev/ttyUSB0@99999999999999999999"\n',
     "out of range"),
]


def _one_line_error(capsys, argv, must_mention: str) -> None:
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, f"exit {code}, stderr {err!r}"
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one line, got {lines!r}"
    assert must_mention in lines[0], f"{must_mention!r} not named in {lines[0]!r}"
    assert "Traceback" not in err


@pytest.mark.parametrize("case,text,mention", CASES, ids=[c[0] for c in CASES])
def test_bad_config_one_line_exit_2(tmp_path, capsys, case, text, mention):
    p = _write(tmp_path, text)
    _one_line_error(capsys, ["check-config", str(p)], mention)
    # and `run` refuses it the same way, before touching any bus
    _one_line_error(capsys, ["run", str(p), "--log-dir", str(tmp_path / "logs")], mention)
    assert not (tmp_path / "logs" / "summary.json").exists()


def test_missing_config_file(tmp_path, capsys):
    _one_line_error(capsys, ["check-config", str(tmp_path / "nope.toml")], "nope.toml")


def test_rig_file_with_negative_mass(tmp_path, capsys):
    rig = _write(tmp_path, RIG.read_text().replace("m_w = 1.87", "m_w = -1.87"), "rig.toml")
    assert "m_w = -1.87" in rig.read_text(), "the rig file's counterweight line moved: update this test"
    p = _write(tmp_path, BASE.replace(str(RIG), str(rig)))
    _one_line_error(capsys, ["check-config", str(p)], "m_w")


def test_log_dir_is_a_file(tmp_path, capsys, monkeypatch):
    p = _write(tmp_path, BASE)
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")    # where an empty --log-dir would have put the run
    (tmp_path / "afile").write_text("x")
    _one_line_error(capsys, ["run", str(p), "--log-dir", str(tmp_path / "afile")], "afile")
    _one_line_error(capsys, ["run", str(p), "--log-dir", str(tmp_path / "afile" / "sub")],
                    f"{str(tmp_path / 'afile')!r} is not a directory")
    _one_line_error(capsys, ["run", str(p), "--log-dir", ""], "--log-dir: empty path")
    _one_line_error(capsys, ["check-config", str(_write(tmp_path, BASE + '[log]\ndir = ""\n', "empty-dir.toml"))],
                    "[log] dir: empty path")
    assert list((tmp_path / "cwd").iterdir()) == []


def test_a_rig_value_beyond_any_rig_is_named_in_its_own_file(tmp_path, capsys):
    """kf = 1e300 would overflow the LQR design, far from the key: the rig file's key is named instead."""
    rig = _write(tmp_path, RIG.read_text().replace("kf = 0.1188", "kf = 1e300"), "rig.toml")
    assert "kf = 1e300" in rig.read_text(), "the rig file's kf line moved: update this test"
    p = _write(tmp_path, BASE.replace(str(RIG), str(rig)).replace('"adrc"', '"lqr"'))
    _one_line_error(capsys, ["check-config", str(p)], f"{rig}: [rig]: kf: 1e+300 is beyond any rig")


def test_a_rig_that_cannot_hover_under_the_clamp_is_refused_whatever_the_shaper(tmp_path, capsys):
    """kf a twelfth of the rig's: hover needs 88.6 V against the 20 V clamp.  The paper's scenarios shape with
    the reference model, which asked nothing of the rig's authority: the flight faulted 22 s in."""
    rig = _write(tmp_path, RIG.read_text().replace("kf = 0.1188", "kf = 0.01"), "weak.toml")
    _one_line_error(capsys, ["run", str(REPO / "configs" / "adrc.toml"), "--rig", str(rig), "--scenario",
                             "paper-attitude", "--log-dir", str(tmp_path / "l")],
                    "[safety] v_max: a clamp of 20 V leaves no thrust above the hover voltage 88.6 V")
    assert not (tmp_path / "l").exists()


@pytest.mark.parametrize("text", ["", "# cut here\n"])
def test_an_empty_rig_file_is_refused_not_flown_as_the_default_rig(tmp_path, capsys, text):
    rig = _write(tmp_path, text, "rig.toml")
    _one_line_error(capsys, ["check-config", str(_write(tmp_path, BASE.replace(str(RIG), str(rig))))],
                    f"{rig}: empty rig file")
    _one_line_error(capsys, ["run", str(_write(tmp_path, BASE)), "--rig", str(rig), "--log-dir", str(tmp_path / "l")],
                    f"{rig}: empty rig file")
    assert not (tmp_path / "l").exists()


def test_sim_rig_off_the_sim_bus_is_refused(tmp_path, capsys):
    """--sim-rig names the embedded rig's file: on another bus nothing would read it."""
    p = _write(tmp_path, BASE)
    _one_line_error(capsys, ["run", str(p), "--bus", "can:virtual:x", "--sim-rig", str(RIG),
                             "--disturbances-on", "none", "--log-dir", str(tmp_path / "l")], "--sim-rig")
    assert not (tmp_path / "l").exists()


@pytest.mark.parametrize("flag,value,mention", [("--rate", "0", "--rate"), ("--duration", "nan", "--duration"),
                                                ("--bus", "can:virtual", "can:virtual"),
                                                ("--clock", "warp", "--clock")])
def test_bad_command_line_values(tmp_path, capsys, flag, value, mention):
    p = _write(tmp_path, BASE)
    with pytest.raises(SystemExit) as ex:  # argparse's own refusals exit through SystemExit
        code = main(["run", str(p), flag, value, "--log-dir", str(tmp_path / "l")])
        raise SystemExit(code)
    assert ex.value.code == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and mention in lines[0], lines


def test_as_a_real_process_no_traceback(tmp_path):
    """The console entry point, in its own process: one line, exit 2 (nothing swallowed by pytest)."""
    p = _write(tmp_path, BASE.replace("rate_hz = 500.0", 'rate_hz = "fast"'))
    r = subprocess.run([sys.executable, "-m", "heli_hil", "run", str(p)], capture_output=True, text=True,
                       env=clean_env(), cwd=str(REPO), timeout=60)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "rate_hz" in r.stderr


def test_good_config_passes_check(tmp_path, capsys):
    p = _write(tmp_path, BASE)
    assert main(["check-config", str(p)]) == 0
    assert "ok" in capsys.readouterr().out


@pytest.mark.parametrize("loop_lines,extra,mention", [
    ("rate_hz = 500.0\n", '[bus]\nspec = "can:nosuch:x"\n', "nosuch"),      # no such python-can interface
    ("rate_hz = 500.0\n", '[bus]\nspec = "can:virtual:x"\noptions = { channel = "y" }\n',
     "options.channel"),                                                    # set by the spec, not an option
    ("rate_hz = 500.0\nspin_us = 5000.0\n", "", "spin_us"),                # more than half a 2 ms period
    ("rate_hz = 15.0\n", "", "rate_hz"),                                   # cannot feed a 50 ms watchdog
    ("rate_hz = 500.0\ncpu = 4096\n", "", "cpu"),                          # no such CPU here
    ("rate_hz = 500.0\ncpu = -1\n", "", "cpu"),
])
def test_bad_loop_and_bus_settings(tmp_path, capsys, loop_lines, extra, mention):
    p = _write(tmp_path, BASE.replace("rate_hz = 500.0\n", loop_lines) + extra)
    _one_line_error(capsys, ["check-config", str(p)], mention)


def test_loop_cpu_is_read_and_pinning_is_reported(tmp_path):
    """[loop] cpu (or --cpu) names the CPU the real-time loop is pinned to; what came of it is reported."""
    import os
    from drivers.realtime import RealtimeReport, pin_cpu
    from heli_hil.config import load_config
    cpus = sorted(os.sched_getaffinity(0))
    p = _write(tmp_path, BASE.replace("rate_hz = 500.0\n", f"rate_hz = 500.0\ncpu = {cpus[-1]}\n"))
    assert load_config(p).cpu == cpus[-1]
    assert load_config(p, cpu=cpus[0]).cpu == cpus[0]
    assert load_config(_write(tmp_path, BASE)).cpu is None
    rep = RealtimeReport()
    pin_cpu(None, rep)                      # not asked: left alone, the CPUs it may use reported
    assert rep.cpu_requested is None and rep.cpus == cpus
    assert rep.to_dict()["cpus"] == cpus


def test_shaper_too_fast_for_the_rate(tmp_path, capsys):
    p = _write(tmp_path, BASE.replace(f'[scenario]\nfile = "{SCEN}"\n',
                                      "[scenario]\nduration_s = 5.0\nshaper = \"model\"\nshaper_wn = 400.0\n"))
    _one_line_error(capsys, ["check-config", str(p)], "shaper_wn")


def test_unwritable_log_dir_is_exit_2(tmp_path, capsys):
    p = _write(tmp_path, BASE)
    _one_line_error(capsys, ["run", str(p), "--log-dir", "/proc/heli-hil-logs"], "heli-hil-logs")


# --- soft limits inside the rig's stops (issue 10) ---------------------------------------------

INLINE = BASE.replace(f'[scenario]\nfile = "{SCEN}"\n', "[scenario]\nduration_s = 5.0\n{segments}")


@pytest.mark.parametrize("text,keys", [
    # a [safety] limit beyond the rig file's stops (+-32 deg pitch, -27.5..+36 deg elevation): never trips
    (BASE + "[safety]\npitch_limit_deg = 40.0\n", ["[safety] pitch_limit_deg", "40", "32", str(RIG)]),
    (BASE + "[safety]\nelevation_max_deg = 38.0\n", ["[safety] elevation_max_deg", "38", "36", str(RIG)]),
    # above the bottom stop the beam starts on: every flight would stop at once
    (BASE + "[safety]\nelevation_min_deg = -20.0\n", ["[safety] elevation_min_deg", "-20", "-27.5"]),
    # scenario references beyond the soft limits (default: the stops less 2 deg)
    (INLINE.format(segments='[[scenario.pitch]]\nkind = "step"\nvalue_deg = 38.0\n'),
     ["[[scenario.pitch]] #1 value", "38.0 deg of pitch", "+-30 deg", "[safety] pitch_limit_deg"]),
    (INLINE.format(segments='[[scenario.elevation]]\nkind = "step"\nvalue = 0.2\n'
                            '[[scenario.elevation]]\nkind = "sine"\noffset_deg = 20.0\namplitude_deg = 15.0\n'
                            'frequency_hz = 0.1\n'),
     ["[[scenario.elevation]] #2 amplitude", "35.0 deg of elevation", "[-29.5, 34] deg"]),
    (INLINE.format(segments='[[scenario.elevation]]\nkind = "step"\nvalue_deg = -31.0\n'),
     ["[[scenario.elevation]] #1 value", "-31.0 deg"]),
    # each segment inside, together beyond: 20 + 15 deg of pitch from t = 2 s
    (INLINE.format(segments='[[scenario.pitch]]\nkind = "step"\nvalue_deg = 20.0\n'
                            '[[scenario.pitch]]\nkind = "step"\nstart = 2.0\nend = 3.0\nvalue_deg = 15.0\n'),
     ["[[scenario.pitch]] #1, #2", "together", "35.0 deg of pitch", "t = 2 s"]),
    # a reference inside the stops but beyond a soft limit set tighter
    (INLINE.format(segments='[[scenario.pitch]]\nkind = "step"\nvalue_deg = 12.0\n') + "[safety]\npitch_limit_deg = 10\n",
     ["[[scenario.pitch]] #1 value", "+-10 deg"]),
], ids=["pitch-limit-beyond-stop", "elevation-max-beyond-stop", "elevation-min-above-bottom-stop",
        "scenario-pitch-38-deg", "scenario-elevation-sine-peak", "scenario-elevation-below-table",
        "scenario-pitch-segments-together", "scenario-beyond-a-tighter-limit"])
def test_limits_beyond_the_stops_and_references_beyond_the_limits_are_refused(tmp_path, capsys, text, keys):
    p = _write(tmp_path, text)
    for argv in (["check-config", str(p)], ["run", str(p), "--log-dir", str(tmp_path / "logs")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and "Traceback" not in err, lines
        assert str(p) in lines[0], lines[0]              # the file
        for k in keys:                                    # the key and the problem
            assert k in lines[0], (k, lines[0])
    assert not (tmp_path / "logs" / "summary.json").exists()


def test_soft_limits_default_to_the_rig_files_stops_less_2_deg(tmp_path, capsys):
    from heli_hil.config import load_config
    rig = _write(tmp_path, RIG.read_text().replace("elevation_max_deg = 36.0", "elevation_max_deg = 30.0")
                 .replace("pitch_limit_deg = 32.0", "pitch_limit_deg = 25.0"), "rig.toml")
    assert "pitch_limit_deg = 25.0" in rig.read_text(), "the rig file's stop lines moved: update this test"
    p = _write(tmp_path, BASE.replace(str(RIG), str(rig)))
    s = load_config(p).safety.to_dict()
    assert s["pitch_limit_deg"] == pytest.approx(23.0) and s["elevation_max_deg"] == pytest.approx(28.0)
    assert s["elevation_min_deg"] == pytest.approx(-29.5)
    d = load_config(_write(tmp_path, BASE, "default.toml")).safety.to_dict()   # rigs/quanser.toml
    assert (d["pitch_limit_deg"], d["elevation_max_deg"]) == pytest.approx((30.0, 34.0))
    # the paper's references (0.2 rad elevation, 0.1 rad pitch) fit; 24 deg of pitch on this rig does not
    q = _write(tmp_path, INLINE.replace(str(RIG), str(rig)).format(
        segments='[[scenario.pitch]]\nkind = "step"\nvalue_deg = 24.0\n'), "pitch24.toml")
    _one_line_error(capsys, ["check-config", str(q)], "+-23 deg")
    # a limit at the stop itself is allowed (the rig's own stop flag then trips first: rig_limit)
    assert main(["check-config", str(_write(tmp_path, BASE + "[safety]\npitch_limit_deg = 32.0\n", "at.toml"))]) == 0
