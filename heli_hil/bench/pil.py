"""Processor-in-the-loop figures: the Cortex-M3 image's sizes and stack, and flights against it in QEMU.

- ``image``: flash (text + data) and RAM (data + bss, the 1.5 KiB stack reserve included) from
  ``arm-none-eabi-size`` of firmware/build/lm3s6965evb/heli-fw.elf, and the deepest stack from GCC's
  ``-fstack-usage`` call graphs (firmware/board/common/stack_depth.py: the main path, one handler and
  the exception frame the processor pushes); the issue's targets beside them.
- one row per flight: ADRC on paper-attitude with ``heli-hil run`` on UART0's pty, ``heli-rig plant`` on
  UART1's (firmware_sim/pil.py), at the host rate and rig sample rate of the row: the host's ticks,
  overruns and missed periods and its exit; the firmware's samples, those whose plant answer did not come
  within the sample (``stale``), those that sent no PlantSample because one was still outstanding
  (``skipped``: the plant steps over them) and those served after the next tick had come (``late``),
  from plant_log.csv; the emulator's cost: QEMU's CPU time per firmware sample, and its sample rate
  against the wall clock (``wall_rate_hz``).  Real time on a shared machine: one run, not a distribution.

``python -m heli_hil.bench.pil [--quick]``.  Rows are ``skipped`` when QEMU or the toolchain is missing.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from firmware_sim import pil

from heli_hil.bench.timing import print_table

REPO = Path(__file__).resolve().parents[2]
COLUMNS = ["case", "host_hz", "rig_hz", "flash_bytes", "ram_bytes", "stack_bytes", "target", "ticks", "overruns",
           "missed", "exit", "samples", "stale", "skipped", "late", "qemu_cpu_us_per_sample", "wall_rate_hz"]
TITLE = ("processor-in-the-loop: the lm3s6965evb image, and ADRC flown against it in qemu-system-arm "
         "(one real-time run each on this machine)")
#: (host rate, rig sample rate): the issue's two host rates against the default 1 kHz rig (the first is the
#: suite's and ``./dev pil``'s)
FLIGHTS = ((500.0, 1000.0), (1000.0, 1000.0))


def _image_row() -> dict:
    elf = pil.build_image()
    out = subprocess.run(["arm-none-eabi-size", str(elf)], capture_output=True, text=True, check=True).stdout
    text, data, bss = (int(x) for x in out.splitlines()[1].split()[:3])
    st = subprocess.run([sys.executable, str(pil.STACK_DEPTH), str(elf.parent / "obj"), "--json"],
                        capture_output=True, text=True, check=True)
    deepest = json.loads(st.stdout)["deepest_bytes"]
    return {"case": "image", "flash_bytes": text + data, "ram_bytes": data + bss, "stack_bytes": deepest,
            "target": "flash <= 32768, RAM <= 8192, stack <= 1024"}


def _flight_row(tmp: Path, host_hz: float, rig_hz: float, duration: float) -> dict:
    rig = pil.pil_rig_file(tmp, rig_hz)   # the rig ./dev pil flies (the firmware's guards widened)
    elf = pil.build_image(rig)
    r = pil.fly_pil(elf, tmp / f"pil-{host_hz:g}-{rig_hz:g}", host_hz, "paper-attitude", duration, rig,
                    echo=lambda *_: None)
    t = r.get("timing") or {}
    c = ((r.get("plant") or {}).get("counters")) or {}
    samples = c.get("samples") or 0
    cpu = r.get("qemu_cpu_s")
    return {"case": "flight", "host_hz": host_hz, "rig_hz": rig_hz, "ticks": t.get("ticks"),
            "overruns": t.get("overruns"), "missed": (r.get("frames") or {}).get("missed"),
            "exit": r.get("exit_reason", f"exit {r.get('exit_code')}"), "samples": samples,
            "stale": c.get("stale"), "skipped": c.get("gap_periods"), "late": c.get("late"),
            "qemu_cpu_us_per_sample": round(cpu / samples * 1e6, 1) if cpu and samples else None,
            "wall_rate_hz": round(r["plant"]["wall_rate_hz"], 1) if (r.get("plant") or {}).get("wall_rate_hz") else None}


def measure(quick: bool = False) -> list[dict]:
    missing = pil.missing_tools()
    if missing:
        return [{"case": "skipped", "exit": f"missing {' '.join(missing)} (scripts/pil PIL_INSTALL=1)"}]
    rows = [_image_row()]
    with tempfile.TemporaryDirectory(prefix="heli-bench-pil-") as d:
        for host_hz, rig_hz in FLIGHTS:
            rows.append(_flight_row(Path(d), host_hz, rig_hz, 5.0 if quick else 15.0))
    return rows


def main(argv: list[str]) -> int:
    print_table(measure("--quick" in argv), COLUMNS, TITLE)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv))
