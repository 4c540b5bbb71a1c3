"""``heli-hil sweep`` as a user runs it: its own process, real lockstep runs, real Dask processes.

One small robustness sweep (two controllers, the nominal rig and three drawn ones, 7 s flights)
is flown one run after another in the sweep's own process (``--workers 0``: the sequential
reference), then on a 2-worker LocalCluster, on a ``dask scheduler`` with two ``dask worker``
processes started here (127.0.0.1 only), and with one of those workers SIGKILLed mid-sweep:
every time the same results, run for run.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests._procs import REPO, Child, clean_env, free_port

DURATION = "12"   # s: take-off and hover, the steps at 10 s, two seconds of them
DASK = str(Path(sys.executable).parent / "dask")

SWEEP = """
[sweep]
name = "t"
controllers = ["adrc", "pid"]
experiment = "paper-attitude"
rig = "quanser"
seed = 3

[draws]
n = 3
spread = 0.05

[draws.parameters]
kf_front_scale = {}
kf_back_scale = {}
m_w = { spread = 0.02 }
mu_e = { spread = 0.3, distribution = "lognormal" }
pitch_offset_deg = { spread_abs = 0.5 }
"""


def _sweep(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "heli_hil", "sweep", *args, "--duration", DURATION],
                          cwd=REPO, env=clean_env(), capture_output=True, text=True, timeout=timeout)


def _doc(out: Path) -> dict:
    return json.loads((out / "sweep.json").read_text())


def _results(doc: dict) -> dict:
    """Everything but where and how long: what must be equal run for run."""
    return {k: v for k, v in doc.items() if k != "execution"}


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("sweep") / "t.toml"
    p.write_text(SWEEP)
    return p


@pytest.fixture(scope="module")
def sequential(sweep_file, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("seq") / "out"
    p = _sweep(str(sweep_file), "--workers", "0", "--out", str(out))
    assert p.returncode == 0, p.stderr
    doc = _doc(out)
    doc["_out"] = str(out)
    return doc


def test_the_sequential_sweep_writes_everything(sequential):
    out = Path(sequential["_out"])
    runs = sequential["runs"]
    assert [r["id"] for r in runs] == [f"{c}/{r}" for c in ("adrc", "pid")
                                       for r in ("nominal", "draw-0000", "draw-0001", "draw-0002")]
    assert all(r["status"] == "passed" and r["tracking"]["elevation"]["ise"] > 0 for r in runs)
    assert len(sequential["draws"]) == 3 and sequential["seed"] == 3
    assert "[draws.parameters]" in sequential["sweep"]["text"]
    for d in sequential["draws"]:
        assert set(d["params"]) == {"kf_front_scale", "kf_back_scale", "m_w", "mu_e", "pitch_offset_deg"}
        assert (out / d["rig_file"]).is_file()
    # the controllers designed from the nominal rig, the embedded rig flew the draw
    r = next(x for x in runs if x["id"] == "adrc/draw-0001")
    assert r["summary"]["rig"] == "quanser-draw-0001"
    nominal_design = next(x for x in runs if x["id"] == "adrc/nominal")["summary"]["design"]
    assert r["summary"]["design"] == nominal_design
    rows = (out / "sweep.csv").read_text().splitlines()
    assert len(rows) == 1 + len(runs) and rows[0].startswith("id,controller,point,rig,draw,status")
    md = (out / "sweep.md").read_text()
    assert "| adrc | passed |" in md and "| pid | passed |" in md and "worst draw" in md
    for png in ("box-elevation.png", "box-pitch.png"):
        assert (out / "figures" / png).stat().st_size > 10_000
    g = sequential["groups"]["adrc"]
    assert g["passed"] == 4 and g["index_spread"]["n"] == 3 and g["worst"]["rig"].startswith("draw-")


def test_a_2_worker_local_cluster_equals_the_sequential_sweep_run_for_run(sweep_file, sequential, tmp_path):
    out = tmp_path / "out"
    p = _sweep(str(sweep_file), "--workers", "2", "--out", str(out))
    assert p.returncode == 0, p.stderr
    doc = _doc(out)
    ex = doc["execution"]
    assert ex["workers"] == 2 and "LocalCluster" in ex["where"]
    assert len({e["worker"] for e in ex["runs"].values()}) == 2    # both flew
    assert doc["runs"] == sequential["runs"]
    assert _results(doc) == {k: v for k, v in _results(sequential).items() if k != "_out"}
    assert (out / "sweep.csv").read_text() == (Path(sequential["_out"]) / "sweep.csv").read_text()


def test_the_same_seed_gives_the_same_sweep_json_and_another_seed_other_draws(sweep_file, sequential, tmp_path):
    p = _sweep(str(sweep_file), "--workers", "0", "--out", str(tmp_path / "again"))
    assert p.returncode == 0, p.stderr
    again = _doc(tmp_path / "again")
    assert _results(again) == {k: v for k, v in _results(sequential).items() if k != "_out"}
    assert (tmp_path / "again" / "sweep.csv").read_bytes() == (Path(sequential["_out"]) / "sweep.csv").read_bytes()

    p = _sweep(str(sweep_file), "--workers", "0", "--seed", "4", "--out", str(tmp_path / "other"))
    assert p.returncode == 0, p.stderr
    other = _doc(tmp_path / "other")
    assert other["seed"] == 4
    for a, b in zip(sequential["draws"], other["draws"]):
        assert all(a["params"][k] != b["params"][k] for k in a["params"])
    by_id = {r["id"]: r for r in sequential["runs"]}
    for r in other["runs"]:
        same = r["tracking"] == by_id[r["id"]]["tracking"]
        assert same == (r["rig"] == "nominal"), r["id"]   # the nominal rig is the nominal rig


def test_a_sign_flipped_controller_fails_on_every_draw_and_is_not_averaged_into_a_spread(tmp_path):
    text = (REPO / "configs" / "adrc.toml").read_text()
    flipped = text.replace("elevation_sign = -1", "elevation_sign = 1")
    assert flipped != text
    cfg = tmp_path / "adrc-flipped.toml"
    cfg.write_text(flipped.replace('config = "rigs/', f'config = "{REPO}/configs/rigs/')
                   .replace('file = "scenarios/', f'file = "{REPO}/configs/scenarios/'))
    out = tmp_path / "out"
    p = _sweep("--controller", "adrc", str(cfg), "--draws", "3", "--seed", "5", "--workers", "0", "--out", str(out))
    assert p.returncode == 1, p.stderr
    doc = _doc(out)
    g = doc["groups"]["adrc-flipped"]
    assert g["passed"] == 0 and g["inside_limits"] == 0 and g["draws"] == 3
    assert g["failed_on_every_draw"] is True
    assert g["spread"] is None and g["index_spread"] is None
    assert g["worst"]["failed"] is True
    flipped_runs = [r for r in doc["runs"] if r["controller"] == "adrc-flipped"]
    assert len(flipped_runs) == 4 and all(r["status"] == "failed" and r["faults"] for r in flipped_runs)
    ok = doc["groups"]["adrc"]
    assert ok["passed"] == 4 and ok["index_spread"]["n"] == 3 and not ok["failed_on_every_draw"]
    md = (out / "sweep.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| adrc-flipped |"))
    assert "**FAILED on every draw**" in row and "no draw passed" in row
    assert "adrc-flipped: passed 0/4 - FAILED on every draw" in p.stdout


def _start_cluster(tmp_path: Path, n_workers: int = 2):
    """A dask scheduler and ``n_workers`` worker processes on 127.0.0.1, each on a port of its own choosing
    (port 0: a port picked free beforehand can be taken by another process before it binds, as happened
    to a worker here); the scheduler's address from its --scheduler-file, the workers' from the scheduler."""
    sfile = tmp_path / "scheduler.json"
    sched = Child([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                   "--scheduler-file", str(sfile)], stderr_path=str(tmp_path / "scheduler.log"))
    deadline = time.monotonic() + 30
    while True:
        try:
            addr = json.loads(sfile.read_text())["address"]
            break
        except (FileNotFoundError, json.JSONDecodeError, KeyError):
            assert time.monotonic() < deadline and sched.proc.poll() is None, \
                f"no dask scheduler: {(tmp_path / 'scheduler.log').read_text()[-2000:]}"
            time.sleep(0.05)
    children = [Child([DASK, "worker", "--scheduler-file", str(sfile), "--host", "127.0.0.1", "--nthreads", "1",
                       "--no-nanny", "--no-dashboard", "--name", f"w{i}"],
                      stderr_path=str(tmp_path / f"worker{i}.log")) for i in range(n_workers)]
    from distributed import Client
    with Client(addr, timeout=20) as c:
        c.wait_for_workers(n_workers, timeout=60)
        by_name = {w["name"]: a for a, w in c.scheduler_info()["workers"].items()}
    return sched, addr, [(child, by_name[f"w{i}"]) for i, child in enumerate(children)]


def _stop(*children: Child) -> None:
    for ch in children:
        ch.terminate()


def test_the_sweep_on_a_dask_scheduler_and_two_dask_worker_processes(sweep_file, sequential, tmp_path):
    sched, addr, workers = _start_cluster(tmp_path)
    try:
        out = tmp_path / "out"
        p = _sweep(str(sweep_file), "--scheduler", addr, "--out", str(out))
        assert p.returncode == 0, p.stderr
        doc = _doc(out)
        assert doc["execution"]["where"] == f"scheduler {addr}" and doc["execution"]["workers"] == 2
        assert {e["worker"] for e in doc["execution"]["runs"].values()} == {w for _, w in workers}
        assert doc["runs"] == sequential["runs"]
    finally:
        _stop(*(w for w, _ in workers), sched)


def test_a_worker_sigkilled_mid_sweep_and_the_sweep_still_completes(sweep_file, sequential, tmp_path):
    sched, addr, workers = _start_cluster(tmp_path)
    (victim, victim_addr), (_, survivor_addr) = workers
    sweep = None
    try:
        from distributed import Client
        out = tmp_path / "out"
        sweep = Child([sys.executable, "-m", "heli_hil", "sweep", str(sweep_file), "--scheduler", addr,
                       "--duration", DURATION, "--out", str(out)])
        with Client(addr, timeout=20) as c:
            deadline = time.monotonic() + 60
            held = []
            while not held:
                assert time.monotonic() < deadline, "the victim never got a run"
                held = [k for k in c.processing().get(victim_addr, ()) if str(k).startswith("heli-run-")]
                time.sleep(0.01)
            victim.proc.kill()                                   # SIGKILL, mid-run
            victim.proc.wait(timeout=10)
        assert victim.proc.returncode == -signal.SIGKILL
        assert sweep.wait(timeout=120) == 0, sweep.stderr_text()
        doc = _doc(out)
        assert doc["complete"] and not doc["missing"]
        assert doc["runs"] == sequential["runs"]                # every result, the same results
        # the runs the victim held when it died were flown again by the survivor
        for k in held:
            rid = doc["runs"][int(str(k).rsplit("-", 1)[1])]["id"]
            assert doc["execution"]["runs"][rid]["worker"] == survivor_addr, rid
    finally:
        if sweep is not None:
            sweep.terminate()
        _stop(*(w for w, _ in workers), sched)


#: runs of the Ctrl-C test: 2 controllers x (nominal + 24 draws).  The Ctrl-C must land before the last
#: run finishes; after the second, 48 remain, about 9 s of flying on two workers here (a 12 s flight
#: takes 0.36 s; with 8 runs 1.1 s remained), against the time this process takes to read a line from a
#: pipe and send a signal.  (The failures that made this test look racy were a suite started in the
#: background, SIGINT ignored in every process: tests/conftest.py's pytest_configure.)
CTRL_C_DRAWS, CTRL_C_RUNS = 24, 50


def test_ctrl_c_cancels_the_sweep_and_writes_what_finished(sweep_file, tmp_path):
    out = tmp_path / "out"
    sweep = Child([sys.executable, "-m", "heli_hil", "sweep", str(sweep_file), "--workers", "2",
                   "--duration", DURATION, "--draws", str(CTRL_C_DRAWS), "--out", str(out)])
    try:
        sweep.wait_for_line(f"[2/{CTRL_C_RUNS}]", timeout=90)
        # how the sweep holds SIGINT as it is sent (ignored, blocked, caught: /proc), for the message
        masks = [ln for ln in Path(f"/proc/{sweep.pid}/status").read_text().splitlines()
                 if ln.startswith(("SigBlk", "SigIgn", "SigCgt"))]
        os.killpg(sweep.pid, signal.SIGINT)     # a Ctrl-C on the terminal: the whole process group
        code = sweep.wait(timeout=60)
        assert code == 130, (f"exit {code} after SIGINT at [2/{CTRL_C_RUNS}]; the sweep's {masks}; its last "
                             f"lines {sweep.lines[-3:]}; stderr {sweep.stderr_text()[-2000:]}")
    finally:
        sweep.terminate()
    doc = _doc(out)
    assert doc["interrupted"] is True and not doc["complete"]
    assert len(doc["runs"]) == CTRL_C_RUNS
    done = [r for r in doc["runs"] if r["status"] is not None]
    assert 2 <= len(done) < CTRL_C_RUNS and len(doc["missing"]) == CTRL_C_RUNS - len(done)
    assert "Interrupted" in (out / "sweep.md").read_text()
    assert "interrupted" in sweep.stderr_text() and "Traceback" not in sweep.stderr_text()


def test_a_draw_reproduces_with_heli_hil_run_from_its_files(sequential):
    out = Path(sequential["_out"])
    r = next(x for x in sequential["runs"] if x["id"] == "pid/draw-0002")
    assert "--sim-rig rigs/draw-0002.toml" in r["reproduce"]
    argv = r["reproduce"].split()
    assert argv[:2] == ["heli-hil", "run"]
    p = subprocess.run([sys.executable, "-m", "heli_hil", *argv[1:]], cwd=out, env=clean_env(),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    one = json.loads((out / "runs" / "pid" / "draw-0002" / "summary.json").read_text())
    assert one["tracking"] == r["tracking"] and one["rig"] == "quanser-draw-0002"


def test_a_tuning_sweep_writes_its_best_point_as_a_ready_config(tmp_path):
    f = tmp_path / "tune.toml"
    f.write_text("""
[sweep]
controllers = ["adrc"]
experiment = "paper-attitude"
rig = "quanser"
index = "elevation.ise"
[tuning]
mode = "grid"
[tuning.parameters]
omega_c_elevation = [1.0, 3.0]
""")
    out = tmp_path / "out"
    p = _sweep(str(f), "--workers", "0", "--out", str(out))
    assert p.returncode == 0, p.stderr
    doc = _doc(out)
    assert [r["id"] for r in doc["runs"]] == ["adrc/p000/nominal", "adrc/p001/nominal"]
    ise = {r["point"]: r["tracking"]["elevation"]["ise"] for r in doc["runs"]}
    best = min(ise, key=ise.get)
    assert doc["best"]["point"] == best and doc["best"]["score"] == ise[best]
    assert doc["groups"][best]["params"] == doc["best"]["params"]
    q = subprocess.run([sys.executable, "-m", "heli_hil", "check-config", str(out / "best.toml")], cwd=tmp_path,
                       env=clean_env(), capture_output=True, text=True, timeout=60)
    assert q.returncode == 0, q.stderr
    import tomllib
    cfg = tomllib.loads((out / "best.toml").read_text())
    assert cfg["controller"]["omega_c_elevation"] == doc["best"]["params"]["omega_c_elevation"]
    assert "Best: **" in (out / "sweep.md").read_text()


def test_non_physical_draws_are_drawn_again_and_counted():
    from firmware_sim.rig_config import load_rig_config
    from heli_hil.schema import ConfigError
    from heli_hil.sweep.draws import draw_rigs, non_physical
    from heli_hil.sweep.spec import ParamSpec

    nominal = load_rig_config(str(REPO / "configs" / "rigs" / "quanser.toml")).params
    wide = [ParamSpec("m_w", nominal.m_w, "uniform", spread=0.6), ParamSpec("m_f", nominal.m_f, "normal", spread=0.8)]
    draws = draw_rigs(nominal, wide, 30, seed=1, v_limit=24.0)
    refused = sum(sum(d.refused.values()) for d in draws)
    assert refused > 0 and all(d.attempts == 1 + sum(d.refused.values()) for d in draws)
    reasons = {r for d in draws for r in d.refused}
    assert reasons <= {"m_f out of range", "counterweight outweighs the beam (it would rise unpowered)",
                       "hover needs more than the 24 V limit on a rotor"}, reasons
    assert all(non_physical(nominal.with_(**d.values), 24.0) is None for d in draws)
    # draw i is draw i, however many are drawn
    assert [d.values for d in draw_rigs(nominal, wide, 5, seed=1, v_limit=24.0)] == [d.values for d in draws[:5]]
    with pytest.raises(ConfigError, match="non-physical 1000 times"):
        draw_rigs(nominal, [ParamSpec("kf", nominal.kf, "normal", spread_abs=0.0),
                            ParamSpec("m_w", nominal.m_w, "uniform", spread_abs=0.0),
                            ParamSpec("m_f", 3.0, "uniform", spread_abs=0.0)], 1, seed=1, v_limit=24.0)


@pytest.mark.parametrize("body,args,what", [
    ("[draws.parameters]\nkf_frnt = {}\n", [], "kf_frnt: unknown parameter"),
    ("[draws]\nspread = -0.1\n", [], "spread: must be >= 0"),
    ("[draws.parameters]\nm_w = { spread = -0.02 }\n", [], "spread: must be >= 0"),
    ("[draws.parameters]\nj_e = {}\n", [], "does not read it"),
    ("[sweep]\ncontroler = [\"adrc\"]\n", [], "controler: unknown key"),
    ("", ["--spread", "-0.05"], "--spread: must be a fraction >= 0"),
    ("", ["--workers", "-1"], "--workers"),
    ("[tuning.parameters]\nomega_c_elevatoin = [1.0]\n", [], "omega_c_elevatoin: not a parameter"),
    ("[draws]\nspread = 1e308\n", [], "bad.toml: [draws]: draw 0 was non-physical"),   # (named no file)
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, body, args, what):
    f = tmp_path / "bad.toml"
    f.write_text('[sweep]\ncontrollers = ["adrc"]\n' + body if not body.startswith("[sweep]") else body)
    out = tmp_path / "o"
    p = _sweep(str(f), *args, "--workers", "0", "--out", str(out), timeout=60) if "--workers" not in args \
        else _sweep(str(f), *args, "--out", str(out), timeout=60)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and what in lines[0] and "Traceback" not in p.stderr, p.stderr
    assert not out.exists()


def test_a_duration_or_an_out_that_cannot_be_is_named_where_it_comes_from(tmp_path):
    """A sweep file's own duration_s named as its key (it was blamed on --duration); an --out no file
    system takes (/proc) is one line, exit 2 (it was a traceback, after the cluster had started)."""
    f = tmp_path / "short.toml"
    f.write_text('[sweep]\ncontrollers = ["adrc"]\nduration_s = 5.0\n')
    p = subprocess.run([sys.executable, "-m", "heli_hil", "sweep", str(f), "--workers", "0", "--out",
                        str(tmp_path / "o")], cwd=REPO, env=clean_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        f"heli-hil sweep: {f}: [sweep] duration_s: 5 s ends before paper-attitude's index window opens (10 s)"]
    for args, says in ((["--duration", "1e9"], "heli-hil sweep: --duration: must be > 0 s and at most 3600 s"),
                       ([str(f.with_name("long.toml"))], "[sweep] duration_s: must be <= 3600")):
        f.with_name("long.toml").write_text('[sweep]\ncontrollers = ["adrc"]\nduration_s = 1e9\n')
        p = subprocess.run([sys.executable, "-m", "heli_hil", "sweep", *args, "--workers", "0", "--out",
                            str(tmp_path / "o")], cwd=REPO, env=clean_env(), capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 2 and says in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    p = _sweep("--controller", "adrc", "--draws", "1", "--workers", "0", "--out", "/proc/heli-hil-sweep", timeout=60)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr, p.stderr
    assert "--out: '/proc/heli-hil-sweep' cannot be written" in p.stderr


def test_a_scheduler_that_does_not_answer_is_one_line_and_exit_2(tmp_path):
    port = free_port()   # nothing listens there
    t0 = time.monotonic()
    p = _sweep("--controller", "adrc", "--draws", "1", "--scheduler", f"tcp://127.0.0.1:{port}",
               "--out", str(tmp_path / "o"), timeout=60)
    took = time.monotonic() - t0
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "--scheduler" in lines[0] and "did not answer" in lines[0], p.stderr
    assert "Traceback" not in p.stderr and not (tmp_path / "o").exists()
    assert took < 20


def test_the_shipped_sweep_files_are_valid():
    from heli_hil.sweep.plan import make_plan
    from heli_hil.sweep.spec import load_spec

    for name in ("robustness", "tuning-adrc"):
        spec = load_spec(name)
        plan = make_plan(spec, Path("/tmp/heli-sweep-check-not-written"))
        assert plan.runs and plan.draws and all(math.isfinite(v) for d in plan.draws for v in d.values.values())
    assert len(make_plan(load_spec("tuning-adrc"), Path("/tmp/x")).points) == 18


def test_a_rig_file_says_a_rotor_is_weaker_and_an_encoder_is_offset():
    from drivers import protocol as P
    from firmware_sim.firmware import RigFirmware
    from heli_plant.models import make_plant
    from heli_plant.params import RigParams
    from firmware_sim.rig_config import FirmwareConfig

    twin, weak = make_plant(RigParams()), make_plant(RigParams(kf_front_scale=0.9))
    for pl in (twin, weak):
        pl.reset(elevation=0.0)
        pl.set_rotor_voltages(8.0, 8.0)
        for _ in range(100):
            pl.step(8.0, 8.0, 0.001)
    assert twin.angles[1] == 0.0 and weak.angles[1] < -1e-4   # the weaker front rotor: nose down in pitch

    def first_encoders(**kw):
        fw = RigFirmware(make_plant(RigParams(**kw)), FirmwareConfig(), None, None)
        return next(P.decode_encoders(p) for fid, p in fw.advance(0.0) if fid == P.ENCODERS)

    base, off = first_encoders(), first_encoders(elevation_offset_deg=1.5, pitch_offset_deg=-2.0)
    assert off[1] - base[1] == P.rad_to_counts(math.radians(-2.0), P.COUNTS_PER_REV_PITCH)
    # elevation counts negative going up (the rig maker's wiring): +1.5 deg reads as -1.5 deg of counts
    assert off[0] - base[0] == P.rad_to_counts(-math.radians(1.5), P.COUNTS_PER_REV_ELEVATION)


def test_random_tuning_points_are_seeded_and_within_their_ranges(tmp_path):
    from heli_hil.sweep.plan import make_plan
    from heli_hil.sweep.spec import load_spec

    f = tmp_path / "r.toml"
    f.write_text('[sweep]\ncontrollers = ["pid"]\nrig = "quanser"\n[tuning]\nmode = "random"\npoints = 6\n'
                 '[tuning.parameters]\nelevation_kp = { min = 60.0, max = 120.0 }\n'
                 'elevation_kd = { min = 20.0, max = 60.0, scale = "log" }\npitch_tf = [0.0, 0.01]\n')

    def points(seed):
        plan = make_plan(load_spec(str(f), seed=seed), tmp_path / "o")
        return [p.values for p in plan.points], plan

    a, plan = points(1)
    assert a == points(1)[0] and a != points(2)[0]
    assert all(60 <= v["elevation_kp"] <= 120 and 20 <= v["elevation_kd"] <= 60 and v["pitch_tf"] in (0.0, 0.01)
               for v in a)
    assert [r.id for r in plan.runs] == [f"pid/p{j:03d}/nominal" for j in range(6)]   # no draws unless asked
    assert not (tmp_path / "o").exists()                                               # planning writes nothing
