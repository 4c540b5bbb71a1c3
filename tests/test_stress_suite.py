"""scripts/stress-suite on a tiny suite of its own: a test that fails on every second run shows in its table
with the runs it failed in; a suite that always passes gives no table and exit 0; the hogs are gone after."""
from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "stress-suite"

TINY = '''
from pathlib import Path

COUNTER = Path(__file__).with_name("counter")


def test_flaky_every_second_run():
    n = int(COUNTER.read_text()) if COUNTER.exists() else 0
    COUNTER.write_text(str(n + 1))
    assert n % 2 == 0, f"run {n + 1}: fails on every second run"


def test_always_passes():
    assert True
'''


def _stress(tmp_path, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), "--python", sys.executable, "--out", str(tmp_path / "out"),
                           *args], capture_output=True, text=True, timeout=300, env=env)


def _processes_with(token: str) -> list[int]:
    """Processes whose environment holds ``token`` (what they inherited from the run that set it)."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if token.encode() in (d / "environ").read_bytes():
                    found.append(int(d.name))
            except OSError:   # gone meanwhile, or not ours to read
                pass
    return found


def test_a_test_failing_every_second_run_is_in_the_table(tmp_path):
    suite = tmp_path / "tiny"
    suite.mkdir()
    (suite / "test_tiny.py").write_text(TINY)
    p = _stress(tmp_path, "-n", "4", "--", str(suite / "test_tiny.py"))
    assert p.returncode == 1, p.stdout + p.stderr
    rows = [line.split() for line in p.stdout.splitlines() if "test_flaky_every_second_run" in line
            and not line.startswith("stress-suite:")]
    assert rows == [[rows[0][0], "2/4", "2,4"]], p.stdout
    assert not any("test_always_passes" in line for line in p.stdout.splitlines()
                   if not line.startswith("stress-suite:"))
    runs = [line for line in p.stdout.splitlines() if line.startswith("stress-suite: run ")]
    assert len(runs) == 4
    assert "2 passed, 0 failed" in runs[0] and "1 passed, 1 failed" in runs[1]
    assert len(list((tmp_path / "out").glob("run-*.xml"))) == 4


def test_a_green_suite_with_a_hog_exits_0_and_leaves_no_hog(tmp_path):
    suite = tmp_path / "green"
    suite.mkdir()
    (suite / "test_green.py").write_text("def test_one():\n    assert 1 + 1 == 2\n")
    # This run's hogs are told from any other (a stress run of the whole suite has its own hog busy
    # meanwhile) by a token in the environment they inherit: none may be left once it has exited.
    token = f"HELI_STRESS_TEST_TOKEN={uuid.uuid4().hex}"
    env = dict(os.environ, HELI_STRESS_TEST_TOKEN=token.split("=", 1)[1])
    p = _stress(tmp_path, "-n", "2", "--hog", "1", "--", str(suite / "test_green.py"), env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "no test failed in any run" in p.stdout and "(hog 1 on CPU" in p.stdout
    assert _processes_with(token) == []


def test_bad_usage_is_exit_2(tmp_path):
    p = _stress(tmp_path, "-n", "0")
    assert p.returncode == 2 and "stress-suite:" in p.stderr and "Traceback" not in p.stderr
