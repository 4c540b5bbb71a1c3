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
    ("calibration-sign", BASE + "[calibration]\nelevation_sign = 2\n", "elevation_sign"),
    ("estimator-negative-cutoff", BASE + "[estimator]\nrate_filter_hz = -1.0\n", "rate_filter_hz"),
    ("not-toml", "[controller\nname = adrc\n", "TOML"),
    ("lockstep-on-can", BASE + 'clock = "lockstep"\n[bus]\nspec = "can:virtual:x"\n', "lockstep"),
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


def test_log_dir_is_a_file(tmp_path, capsys):
    p = _write(tmp_path, BASE)
    (tmp_path / "afile").write_text("x")
    _one_line_error(capsys, ["run", str(p), "--log-dir", str(tmp_path / "afile")], "afile")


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
])
def test_bad_loop_and_bus_settings(tmp_path, capsys, loop_lines, extra, mention):
    p = _write(tmp_path, BASE.replace("rate_hz = 500.0\n", loop_lines) + extra)
    _one_line_error(capsys, ["check-config", str(p)], mention)


def test_shaper_too_fast_for_the_rate(tmp_path, capsys):
    p = _write(tmp_path, BASE.replace(f'[scenario]\nfile = "{SCEN}"\n',
                                      "[scenario]\nduration_s = 5.0\nshaper_wn = 400.0\n"))
    _one_line_error(capsys, ["check-config", str(p)], "shaper_wn")


def test_unwritable_log_dir_is_exit_2(tmp_path, capsys):
    p = _write(tmp_path, BASE)
    _one_line_error(capsys, ["run", str(p), "--log-dir", "/proc/heli-hil-logs"], "heli-hil-logs")
