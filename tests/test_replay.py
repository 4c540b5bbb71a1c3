"""``heli-rig replay``: a run recorded from a model replays through that model to its own angles,
and through another model to measurably different ones.

The recording is made here, independently of the replay code: the plant is
driven open-loop at 500 Hz with known voltages (each held over its tick, as
the rig holds a command) and its angles written as a telemetry.csv with the
contract's columns plus extra ones.
"""
from __future__ import annotations

import csv
import math

import numpy as np
import pytest

import _procs
from firmware_sim.cli import main
from heli_plant.models import make_plant
from heli_plant.params import RigParams, linear_coefficients

RATE = 500.0
SECONDS = 8.0


def record(path, model: str = "full") -> np.ndarray:
    """Drive ``model`` open-loop and write telemetry.csv; returns the true angles (n, 3)."""
    plant = make_plant(RigParams(model=model))
    v_op = linear_coefficients(plant.params).v_op
    n = int(SECONDS * RATE) + 1
    angles = np.empty((n, 3))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "mode", "ref_elevation", "ref_pitch", "ref_travel", "elevation", "pitch", "travel",
                    "v_front", "v_back", "tick"])
        for i in range(n):
            t = i / RATE
            vf = round(v_op + 2.0 + 1.0 * math.sin(2 * math.pi * 0.4 * t), 3)
            vb = round(v_op + 2.0 - 1.0 * math.sin(2 * math.pi * 0.4 * t + 0.5), 3)
            eps, rho, lam = plant.angles
            angles[i] = eps, rho, lam
            w.writerow([f"{t:.6f}", "flying", 0.1, 0.0, 0.0, f"{eps:.9f}", f"{rho:.9f}", f"{lam:.9f}",
                        vf, vb, i])
            plant.step(vf, vb, 1.0 / RATE)
    return angles


@pytest.fixture
def telemetry(tmp_path):
    path = tmp_path / "telemetry.csv"
    return path, record(path)


def rig_file(tmp_path, model: str):
    p = tmp_path / f"{model}.toml"
    p.write_text(f'[rig]\nmodel = "{model}"\n')
    return str(p)


def read_prediction(path):
    with open(path) as fh:
        header = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    return header, data


def test_replay_through_the_recording_model_reproduces_its_angles(tmp_path, telemetry, capsys):
    inp, truth = telemetry
    out = tmp_path / "predicted.csv"
    assert main(["replay", "--input", str(inp), "--out", str(out), "--config", rig_file(tmp_path, "full")]) == 0
    header, data = read_prediction(out)
    assert header == ["t", "pred_elevation", "pred_pitch", "pred_travel", "elevation", "pitch", "travel"]
    assert data.shape == (truth.shape[0], 7)
    assert np.ptp(truth[:, 0]) > 0.1 and np.ptp(truth[:, 1]) > 0.05  # the run really moved
    # same model, same held voltages: only the csv's 1e-9 rad rounding of the start separates them
    assert np.max(np.abs(data[:, 1:4] - truth)) < 1e-5
    assert np.allclose(data[:, 4:7], truth, atol=1e-6)  # measured columns copied beside
    stdout = capsys.readouterr().out
    assert "rmse_deg" in stdout and "elevation" in stdout and "model full" in stdout


def test_replay_through_another_model_predicts_measurably_different_angles(tmp_path, telemetry):
    inp, truth = telemetry
    out = tmp_path / "predicted.csv"
    assert main(["replay", "--input", str(inp), "--out", str(out), "--model", "quanser-nonlinear"]) == 0
    _, data = read_prediction(out)
    err = np.max(np.abs(data[:, 1:4] - truth), axis=0)
    # no damping, no rotor lag, no end stops: over 8 s the angles part by far more than 0.01 rad
    assert err.max() > 0.01, err


def test_replay_runs_as_heli_rig_process(tmp_path, telemetry):
    inp, _ = telemetry
    out = tmp_path / "predicted.csv"
    child = _procs.spawn_module("firmware_sim", "replay", "--input", str(inp), "--out", str(out),
                                "--model", "brentari")
    assert child.wait(timeout=60) == 0
    child.wait_for_line("max_abs_deg", timeout=10)
    assert out.exists() and read_prediction(out)[1].shape[0] == int(SECONDS * RATE) + 1


@pytest.mark.parametrize("content, says", [
    ("t,elevation,pitch,travel,v_front,v_back\n0,0,0,0,1,1\n", "'ref_elevation' missing"),
    ("t,ref_elevation,ref_pitch,ref_travel,elevation,pitch,travel,v_front,v_back\n"
     "0,0,0,0,0,0,0,1,1\n0.002,0,0,0,0,0,0,x,1\n", "row"),
    ("t,ref_elevation,ref_pitch,ref_travel,elevation,pitch,travel,v_front,v_back\n"
     "0,0,0,0,0,0,0,1,1\n0.002,0,0,0,0,0,0,1,1\n0.002,0,0,0,0,0,0,1,1\n", "row 4: column 't'"),
    ("t,ref_elevation,ref_pitch,ref_travel,elevation,pitch,travel,v_front,v_back\n"
     "0,0,0,0,0,0,0,1,1\n0.002,0,0,0,0,0,0,nan,1\n", "'v_front' is not finite"),
    ("t,ref_elevation,ref_pitch,ref_travel,elevation,pitch,travel,v_front,v_back\n0,0,0,0,0,0,0,1,1\n",
     "at least 2"),
    # a damaged row's number beyond any rig (it overflowed the model: an inf RMSE, exit 0)
    ("t,ref_elevation,ref_pitch,ref_travel,elevation,pitch,travel,v_front,v_back\n"
     "0,0,0,0,0,0,0,1,1\n0.002,0,0,0,0,1e308,0,1,1\n", "row 3: column 'pitch': 1e+308 is beyond any rig"),
    ("t,ref_elevation,ref_pitch,ref_travel,elevation,pitch,travel,v_front,v_back\n"
     "0,0,0,0,0,0,0,1,1\n0.002,0,0,0,0,0,0,1,-2e6\n", "row 3: column 'v_back'"),
    # a gap: rows missing, which the model crossed as one step of the row's voltages
    ("t,ref_elevation,ref_pitch,ref_travel,elevation,pitch,travel,v_front,v_back\n"
     "0,0,0,0,0,0,0,1,1\n0.002,0,0,0,0,0,0,1,1\n5.002,0,0,0,0,0,0,1,1\n", "row 4: column 't' jumps 5 s"),
])
def test_bad_telemetry_is_exit_2_one_line_naming_file(tmp_path, capsys, content, says):
    inp = tmp_path / "telemetry.csv"
    inp.write_text(content)
    assert main(["replay", "--input", str(inp), "--out", str(tmp_path / "p.csv"), "--model", "paper-linear"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(inp) in err and says in err, err


def test_a_flight_killed_mid_row_is_replayed_without_its_cut_row_and_said(tmp_path, telemetry, capsys):
    """A flight killed while writing leaves its last row cut: replay leaves that row out, in one line on stderr,
    and predicts every whole row as the whole log's replay does."""
    inp, _ = telemetry
    whole = tmp_path / "whole.csv"
    assert main(["replay", "--input", str(inp), "--out", str(whole)]) == 0
    text = inp.read_text()
    cut = tmp_path / "cut.csv"
    cut.write_text(text[:text.rstrip("\n").rfind("\n") + 8])   # the last row's first 7 characters
    rows = text.count("\n") - 1
    capsys.readouterr()
    assert main(["replay", "--input", str(cut), "--out", str(tmp_path / "p.csv")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [f"heli-rig replay: {cut}: row {rows + 1} cut short (1 of 11 fields, no line end): left out"], err
    assert (tmp_path / "p.csv").read_text().splitlines() == whole.read_text().splitlines()[:-1]


def test_replay_and_identify_refuse_to_write_over_their_input(tmp_path, telemetry, capsys):
    inp, _ = telemetry
    before = inp.read_bytes()
    same = str(inp.parent / "." / inp.name)          # the same file by another spelling
    assert main(["replay", "--input", str(inp), "--out", same]) == 2
    assert capsys.readouterr().err.strip() == f"heli-rig replay: --out {same}: is the --input file (it would be overwritten)"
    assert main(["identify", "--input", str(inp), "--out", same]) == 2
    assert "is a --input file" in capsys.readouterr().err
    assert main(["identify", "--input", str(tmp_path / "x.csv"), "--validate", str(inp), "--out", str(inp)]) == 2
    assert "is a --validate file" in capsys.readouterr().err
    assert inp.read_bytes() == before


def test_replay_missing_input_and_bad_model_are_usage_errors(tmp_path, capsys):
    assert main(["replay", "--input", str(tmp_path / "none.csv"), "--out", str(tmp_path / "p.csv")]) == 2
    assert "none.csv" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["replay", "--input", "x", "--out", "y", "--model", "nope"])
    assert exc.value.code == 2


def test_a_log_starting_a_count_below_the_table_is_replayed_from_the_stop(tmp_path, telemetry):
    """Real logs may start just outside the model's stop (-27.6 deg): replayed from the stop, not refused."""
    path, _ = telemetry
    lines = path.read_text().splitlines()
    cols = lines[1].split(",")
    cols[5] = f"{math.radians(-27.6):.9f}"
    lines[1] = ",".join(cols)
    path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "pred.csv"
    assert main(["replay", "--input", str(path), "--out", str(out)]) == 0
    header, data = read_prediction(out)
    assert data[0, header.index("pred_elevation")] == pytest.approx(math.radians(-27.5))


def test_the_prediction_is_written_through_a_link_with_the_files_mode_and_to_a_device(tmp_path, telemetry):
    """--out a link: its target rewritten (the link stays a link), the target's mode kept; --out /dev/stdout
    (not a regular file) written directly (the temporary file beside it failed: /dev/.stdout.PID.tmp)."""
    import os
    import stat
    import subprocess
    import sys
    from tests._procs import REPO, clean_env
    inp, _ = telemetry
    target = tmp_path / "pred.csv"
    target.write_text("old\n")
    os.chmod(target, 0o640)
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    assert main(["replay", "--input", str(inp), "--out", str(link)]) == 0
    assert link.is_symlink() and target.read_text().startswith("t,") and stat.S_IMODE(target.stat().st_mode) == 0o640
    p = subprocess.run([sys.executable, "-m", "firmware_sim", "replay", "--input", str(inp), "--out", "/dev/stdout"],
                       cwd=REPO, env=clean_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines()[0] == target.read_text().splitlines()[0]
    assert p.stdout.count("\n") > target.read_text().count("\n")     # the prediction, then the summary lines
