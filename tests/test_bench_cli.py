"""``heli-hil bench``'s command line: sections by name, one section alone, an unknown one refused, the README's
table made from the run's JSON."""
from __future__ import annotations

import json
import subprocess
import sys

from heli_hil.bench.report import markdown_table
from heli_hil.bench.run_all import SECTIONS


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "heli_hil", "bench", *args], capture_output=True, text=True,
                          timeout=600)


def test_list_names_every_section():
    p = _bench("--list")
    assert p.returncode == 0, p.stderr
    assert [line.split()[0] for line in p.stdout.splitlines()] == [s.name for s in SECTIONS]


def test_only_controllers_writes_only_that_section(tmp_path):
    out = tmp_path / "b.json"
    p = _bench("--only", "controllers", "--quick", "--out", str(out), "--markdown")
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())
    assert r["sections"] == ["controllers"]
    assert set(r) - {"machine", "quick", "long", "sections", "total_seconds"} == {"controllers"}
    assert any(row["what"] == "adrc step" for row in r["controllers"]["rows"])
    # the README's table from the same run: one row for the section, nothing of the others
    table = markdown_table(r)
    assert table in p.stdout
    rows = [line for line in table.splitlines() if line.startswith("| ") and not line.startswith("| what")]
    assert len(rows) == 1 and rows[0].startswith("| controller step") and "<= 5 us" in rows[0]


def test_an_unknown_section_is_one_line_and_exit_2():
    p = _bench("--only", "controllers,warp-drive")
    assert p.returncode == 2
    assert p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "warp-drive" in lines[0] and "no such section" in lines[0] and "controllers" in lines[0]
    assert "Traceback" not in p.stderr
