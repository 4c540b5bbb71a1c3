"""The embedded rig's sample path in C (firmware_sim.c_rig) against the Python path it replaces.

Both run on the same C core and compiled plant; the C path does a sample's glue (the plant step,
the encoders, the core's sample, the frames, the log row) in one call for every sample due.  They
must be indistinguishable: the same frames at every call, the same voltages and state, the same
rig_log.csv / rig_rx.csv bytes (on disk at every flush, not only at the end), the same PlantError.
"""
from __future__ import annotations

import filecmp
import json
import math

import pytest
from hypothesis import given, settings, strategies as st

from drivers import protocol as P
from firmware_sim import c_rig
from firmware_sim.firmware import RigFirmware, RigLog
from firmware_sim.injection import Injection
from firmware_sim.rig_config import FirmwareConfig
from heli_plant.cbuild import unavailable
from heli_plant.models import PlantError, make_plant
from heli_plant.params import RigParams
from heli_hil.cli import main
from tests._cores import assert_cppcheck_clean, assert_pedantic_without_data, c_core_unavailable, in_ci
from tests._runs import RIGS, summary

_why_not = c_core_unavailable() or unavailable(c_rig.load)
pytestmark = pytest.mark.skipif(_why_not is not None and not in_ci(),
                                reason=f"the C sample path cannot be built here: {_why_not}")

DISTURBANCES = [
    {"axis": "elevation", "kind": "step", "start": 0.3, "amplitude": 0.4},
    {"axis": "pitch", "kind": "pulse", "start": 0.5, "duration": 0.25, "amplitude": -0.7},
    {"axis": "pitch", "kind": "sine", "start": 0.2, "amplitude": 0.3, "frequency_hz": 1.7, "end": 1.4},
    {"axis": "elevation", "kind": "sine", "start": 0.0, "amplitude": 0.1, "frequency_hz": 3.0, "phase_deg": 40},
]


def _rig(tmp, path: str, *, injection=None, clock="power_on", flush_rows=1000, log=True, rate_hz=1000.0,
         params=None) -> RigFirmware:
    plant = make_plant(params or RigParams(), core="c")
    cfg = FirmwareConfig(core="c", sample_rate_hz=rate_hz)
    fw = RigFirmware(plant, cfg, injection, RigLog(tmp / path, flush_rows) if log else None,
                     injection_clock=clock)
    if path == "python":
        fw._c_path, fw.sample_path = None, "python"   # the Python path on the same core and plant
    return fw


def _script(rate_hz: float = 500.0, seconds: float = 1.6):
    """A host's frames at its ticks: arm, then motor commands that move (and reach the clamp), heartbeats."""
    seq = 0
    n = int(seconds * rate_hz)
    out = []
    for i in range(n):
        t = (i + 1) / rate_hz
        frames = []
        if i in (5, 8):
            frames.append((P.ENABLE, P.encode_enable(P.CMD_ARM, seq=seq)))
        if i > 10:
            v = 7.0 + 6.0 * math.sin(3.0 * t) + (30.0 if 400 < i < 420 else 0.0)
            frames.append((P.MOTOR_COMMAND, P.encode_motor_command(v, 14.0 - v, seq & 0xFFFF, 0)))
            seq += 1
        if i % 10 == 0:
            frames.append((P.HOST_HEARTBEAT, P.encode_host_heartbeat(i & 0xFF, P.HOST_FLYING)))
        if i % 97 == 50:   # what the core's types cannot hold (a payload past 8 bytes, an id past 11 bits)
            frames += [(P.MOTOR_COMMAND, b"\x01" * 9), (0x900, b"\x02"), (0x7FF, b"")]
        out.append((t, frames))
    return out


def _fly(fw: RigFirmware, script) -> list:
    """Every advance's frames and the voltages after each call, in order."""
    seen = []
    for t, frames in script:
        seen.append(("adv", t, list(fw.advance(t)), fw.voltages, fw.sample))
        for fid, payload in frames:
            fw.receive(fid, payload, t)
            seen.append(("rx", t, fw.voltages, fw.armed, fw.flags, fw.fault))
    return seen


def _same_files(tmp, *names) -> None:
    for name in names:
        assert filecmp.cmp(tmp / "c" / name, tmp / "python" / name, shallow=False), name


CASES = {
    "nothing injected, 500 Hz host": dict(),
    "disturbances on the rig's clock": dict(injection=DISTURBANCES),
    "disturbances from each arming": dict(injection=DISTURBANCES, clock="arm"),
    "a flush every 7 rows": dict(injection=DISTURBANCES, flush_rows=7),
    "no log": dict(log=False),
    "a 2 kHz rig": dict(injection=DISTURBANCES, rate_hz=2000.0),
    "brentari": dict(params=RigParams(model="brentari")),
    "the C log buffer full before a flush": dict(injection=DISTURBANCES, rate_hz=2000.0, flush_rows=100000),
}


@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_the_c_path_gives_the_python_paths_frames_state_and_logs(tmp_path, case):
    kw = dict(CASES[case])
    if kw.get("injection") is not None:
        kw["injection"] = Injection.from_tables(kw["injection"], [], "test")
    script = _script()
    runs = {}
    for path in ("c", "python"):
        fw = _rig(tmp_path, path, **kw)
        assert fw.sample_path == path
        runs[path] = (fw, _fly(fw, script))
    (fc, seen_c), (fp, seen_p) = runs["c"], runs["python"]
    assert seen_c == seen_p
    assert fc.armed and fc.counters.applied > 500   # the script flew the rig: the comparison covers it
    assert fc.plant.state == fp.plant.state and fc.core.k == fp.core.k
    fc.close(), fp.close()
    if kw.get("log", True):
        _same_files(tmp_path, "rig_log.csv", "rig_rx.csv")
        assert json.loads((tmp_path / "c" / "rig_summary.json").read_text())["sample_path"] == "c"


def _sizes(tmp, path: str) -> tuple[int, int]:
    return (tmp / path / "rig_log.csv").stat().st_size, (tmp / path / "rig_rx.csv").stat().st_size


@pytest.mark.parametrize("flush_rows", [13, 1, 0])
def test_the_rig_logs_on_disk_are_the_same_at_every_flush(tmp_path, flush_rows):
    """Both logs reach their files every flush_rows samples on both paths (a reader mid-flight sees the same)."""
    inj = Injection.from_tables(DISTURBANCES, [], "test")
    fws = {p: _rig(tmp_path, p, injection=inj, flush_rows=flush_rows) for p in ("c", "python")}
    sizes = {p: [] for p in fws}
    for t, frames in _script(seconds=0.8):
        for p, fw in fws.items():
            fw.advance(t)
            for fid, payload in frames:
                fw.receive(fid, payload, t)
            sizes[p].append(_sizes(tmp_path, p))
    assert sizes["c"] == sizes["python"]
    assert len({a for a, _ in sizes["c"]}) > 20 and len({b for _, b in sizes["c"]}) > 20   # grown flush by flush


def test_a_plant_failure_on_the_c_path_is_the_python_paths(tmp_path):
    """The state made non-finite mid-flight: the same PlantError, motors stopped, and after it the same frames,
    files on disk and answers to what the host still sends (a payload or an id no core type holds among them)."""
    script = _script()
    out = {}
    for path in ("c", "python"):
        fw = _rig(tmp_path, path, flush_rows=5)
        seen = _fly(fw, script[:300])
        fw.plant.state[4] = math.nan
        with pytest.raises(PlantError) as err:
            fw.advance(script[300][0])
        seen.append(("after", list(fw.advance(script[301][0])), fw.voltages, fw.armed, fw.sample))
        assert fw.voltages == (0.0, 0.0) and not fw.armed
        for t, frames in script[302:340]:
            fw.advance(t)
            for fid, payload in frames + [(P.MOTOR_COMMAND, b"\x00" * 300), (0x12345, b"\x01"), (-1, b"")]:
                fw.receive(fid, payload, t)
            seen.append(("late", t, fw.voltages, fw.armed, fw.flags, _sizes(tmp_path, path)))
        out[path] = (str(err.value), fw.plant_failed, seen)
        fw.close()
    assert out["c"] == out["python"]
    assert "not finite" in out["c"][0]
    _same_files(tmp_path, "rig_log.csv", "rig_rx.csv")


def test_an_angle_past_any_encoder_count_raises_as_the_python_path_does(tmp_path):
    out = {}
    for path in ("c", "python"):
        fw = _rig(tmp_path, path)
        _fly(fw, _script(seconds=0.1))
        fw.plant.state[2] = 1e306   # travel: finite, past what a count can hold
        with pytest.raises(OverflowError):
            fw.advance(0.2)
        out[path] = (fw.sample, fw.plant.state, fw.voltages)
        fw.close()
    assert out["c"] == out["python"]
    _same_files(tmp_path, "rig_log.csv", "rig_rx.csv")


@pytest.mark.parametrize("fault", [
    {"kind": "thrust_loss", "rotor": "front", "factor": 0.7, "start": 0.1},
    {"kind": "encoder_bias", "axis": "pitch", "bias_deg": 2.0, "start": 0.1},
    {"kind": "encoder_silent", "start": 0.1, "end": 0.2},
], ids=["plant fault", "encoder fault", "silence"])
def test_injected_faults_run_on_the_python_path_and_say_why(tmp_path, fault):
    fw = _rig(tmp_path, "c", injection=Injection.from_tables(DISTURBANCES, [fault], "test"))
    assert fw.sample_path == "python" and fw.sample_path_note == "injected faults"
    fw.close()
    s = json.loads((tmp_path / "c" / "rig_summary.json").read_text())
    assert (s["sample_path"], s["sample_path_note"]) == ("python", "injected faults")


def test_the_python_core_or_plant_runs_the_python_path(tmp_path):
    fw = RigFirmware(make_plant(RigParams(), core="c"), FirmwareConfig(core="python"))
    assert (fw.sample_path, fw.sample_path_note) == ("python", None)
    fw = RigFirmware(make_plant(RigParams(), core="python"), FirmwareConfig(core="c"))
    assert (fw.sample_path, fw.sample_path_note) == ("python", "the Python plant")


def test_a_lockstep_flight_says_its_sample_path_and_gives_the_python_paths_files(tmp_path, monkeypatch):
    """paper-attitude (its disturbances on the embedded rig) at 500 Hz, the C core: the same telemetry.csv
    and rig logs whichever path ran the samples; summary.json names the path."""
    rig = tmp_path / "c-core.toml"
    rig.write_text((RIGS / "quanser.toml").read_text() + '\n[firmware]\ncore = "c"\n')
    for path in ("c", "python"):
        if path == "python":
            monkeypatch.setattr(c_rig, "unsupported", lambda fw: "off for the test")
        d = tmp_path / path
        assert main(["run", str(RIGS.parent / "adrc.toml"), "--scenario", "paper-attitude", "--duration", "12",
                     "--rate", "500", "--sim-rig", str(rig), "--log-dir", str(d)]) == 0
    assert summary(tmp_path / "c")["rig_sample_path"] == "c"
    assert summary(tmp_path / "python")["rig_sample_path"] == "python (off for the test)"
    _same_files(tmp_path, "telemetry.csv", "rig_log.csv", "rig_rx.csv")


def test_the_source_compiles_clean_as_c99_pedantic_with_no_globals_and_cppcheck_clean(tmp_path):
    assert_pedantic_without_data(tmp_path, c_rig.CFLAGS, c_rig.INCLUDES, c_rig.SOURCES[0])
    assert_cppcheck_clean(c_rig.INCLUDES, (c_rig.SOURCES[0],))


def test_core_auto_runs_the_c_core_where_it_builds_and_says_so(tmp_path):
    fw = RigFirmware(make_plant(RigParams(), core="c"), FirmwareConfig(core="auto"), None, RigLog(tmp_path / "l"))
    assert fw.config.core == "c" and fw.sample_path == "c"
    fw.close()
    s = json.loads((tmp_path / "l" / "rig_summary.json").read_text())
    assert s["firmware"]["core"] == "c" and s["sample_path"] == "c"


def test_core_auto_without_the_c_core_runs_the_python_one_said_once(monkeypatch, capsys):
    from firmware_sim import c_core, firmware
    def unavailable(cfg):
        raise c_core.CoreUnavailable("firmware/core: no C compiler (a test's stand-in)")
    monkeypatch.setattr(c_core, "CCore", unavailable)
    monkeypatch.setattr(firmware, "_AUTO_SAID", False)
    for _ in range(2):
        fw = RigFirmware(make_plant(RigParams(), core="c"), FirmwareConfig(core="auto"))
        assert fw.config.core == "python" and fw.sample_path == "python"
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the C core is unavailable" in err[0] and "a test's stand-in" in err[0]
    with pytest.raises(c_core.CoreUnavailable):   # "c" asked for by name still refuses
        RigFirmware(make_plant(RigParams(), core="c"), FirmwareConfig(core="c"))


def test_a_rig_file_without_a_core_runs_auto_and_one_naming_python_runs_python(tmp_path):
    from firmware_sim.rig_config import load_rig_config
    named = tmp_path / "named.toml"
    named.write_text((RIGS / "quanser.toml").read_text() + '\n[firmware]\ncore = "python"\n')
    assert load_rig_config(RIGS / "quanser.toml").firmware.core == "auto"
    assert load_rig_config(None).firmware.core == "auto"
    assert load_rig_config(named).firmware.core == "python"


def _fixed(x: float, digits: int) -> str:
    ffi, lib = c_rig.load()
    buf = ffi.new("char[]", 512)
    n = lib.er_format_fixed(buf, 512, x, digits)
    return ffi.string(buf, n).decode()


_HARD = [0.0, -0.0, 0.5, 1.5, 2.5, -2.5, 0.125, 0.375, -0.625, 1e-9, -1e-9, 4.5e-7, 5e-7, 0.0005, 0.0015,
         123456.0000005, 2.675, 1.0000005, 0.1, 0.7, 3.141592653589793, 9.9999995, 99999.9999995, 1e8, -3e8,
         2.0 ** 51 / 1e7, 2.0 ** 51 / 1e7 * 1.0000001, 1e300, -1e300, 5e-324]


@pytest.mark.parametrize("digits", [0, 3, 6, 7])
def test_the_c_rows_fixed_point_formatter_is_pythons_on_ties_and_their_neighbours(digits):
    for x in _HARD:
        for v in (x, math.nextafter(x, math.inf), math.nextafter(x, -math.inf)):
            assert _fixed(v, digits) == "%.*f" % (digits, v), (v, digits)
    for k in range(-3000, 3000):   # every half step of the last digit: ties where they are exact, else near
        v = (k + 0.5) / 10 ** digits
        assert _fixed(v, digits) == "%.*f" % (digits, v), (v, digits)


@settings(max_examples=3000, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False, width=64), st.sampled_from([0, 1, 3, 6, 7]))
def test_the_c_rows_fixed_point_formatter_is_pythons_on_any_double(x, digits):
    assert _fixed(x, digits) == "%.*f" % (digits, x)
