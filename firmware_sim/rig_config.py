"""A whole rig TOML file: the plant's ``[rig]``, the firmware's ``[firmware]``, and injected
``[[disturbances]]`` / ``[[faults]]``.

``params.load_rig_file`` stays the one reader of ``[rig]`` (and of which tables a
rig file may have); this module adds the firmware's settings and the injection
tables, so the embedded ``sim`` bus and the ``heli-rig`` process read a rig file
the same way.  Every error is one ``RigConfigError`` line naming file and key.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

from heli_plant.params import RigConfigError, RigParams, load_rig_file, read_toml, validate

from .injection import Injection, InjectionError


#: the values of ``[firmware] core``
FIRMWARE_CORES = ("python", "c", "auto")


@dataclass(frozen=True)
class FirmwareConfig:
    """What the rig's microcontroller is set to (``[firmware]`` of a rig file)."""
    sample_rate_hz: float = 1000.0     # encoder sampling and plant step rate
    watchdog_ms: float = 50.0          # no valid command/heartbeat this long while armed -> trip
    v_limit: float = 24.0              # |V| the firmware clamps every command to (amplifier limit)
    status_period_ms: float = 20.0     # RigStatus period (also sent at once on any change)
    heartbeat_period_ms: float = 100.0 # RigHeartbeat period
    elevation_sign: int = -1           # the rig maker wires elevation negative going up (DBC comment)
    limit_margin_deg: float = 0.5      # within this of an end stop counts as sitting on it
    log_flush_rows: int = 1000         # rig log rows between explicit flushes (off the per-sample path)
    encoder_max_rate_deg_s: float = 3000.0  # an encoder moving faster than this in one sample: FAULT_ENCODER
    overcurrent_a: float = 5.0         # a motor's current above this for overcurrent_ms: FAULT_OVERCURRENT
    overcurrent_ms: float = 20.0
    motor_resistance_ohm: float = 2.0  # what a stalled rotor's current is |V| / this (assumed: not in rig-facts)
    #: samples in a row without a fresh encoder reading (a silent encoder interface or plant link):
    #: FAULT_ENCODER_SILENT; 20 is 20 ms at 1 kHz, inside the host's 50 ms watchdog; 0 never
    encoder_silent_samples: int = 20
    #: which firmware core runs the rules: "python", "c" (firmware/core) or "auto" (the C one where it builds,
    #: else the Python one, said once on stderr; rig_summary.json firmware.core names the one that ran); the
    #: two take every decision alike (tests/test_firmware_cores.py), the C one with its samples in one call
    core: str = "auto"

    @property
    def sample_period(self) -> float:
        return 1.0 / self.sample_rate_hz

    @classmethod
    def from_table(cls, table: Mapping[str, Any] | None, where: str = "[firmware]") -> "FirmwareConfig":
        """FirmwareConfig from a TOML table; unknown keys and impossible values are RigConfigErrors."""
        if table is None:
            table = {}
        if not isinstance(table, Mapping):
            raise RigConfigError(f"{where}: expected a table")
        known = {f.name: f for f in fields(cls)}
        kw: dict[str, Any] = {}
        for key, value in table.items():
            f = known.get(key)
            if f is None:
                raise RigConfigError(f"{where}: {key}: unknown key (known: {', '.join(sorted(known))})")
            if f.type in ("str", str):
                if not isinstance(value, str):
                    raise RigConfigError(f"{where}: {key}: expected a string, got {value!r}")
            elif f.type in ("int", int):
                if isinstance(value, bool) or not isinstance(value, int):
                    raise RigConfigError(f"{where}: {key}: expected a whole number, got {value!r}")
            else:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise RigConfigError(f"{where}: {key}: expected a number, got {value!r}")
                if not math.isfinite(value):
                    raise RigConfigError(f"{where}: {key}: {value!r} is not finite")
                value = float(value)
            kw[key] = value
        return cls(**kw).validated(where)

    def validated(self, where: str = "[firmware]") -> "FirmwareConfig":
        """Raise RigConfigError for a setting no rig firmware can run with; return self."""
        def bad(key: str, why: str) -> RigConfigError:
            return RigConfigError(f"{where}: {key}: {why}, got {getattr(self, key)!r}")

        if not 50.0 <= self.sample_rate_hz <= 20000.0:
            raise bad("sample_rate_hz", "must be from 50 to 20000 Hz")
        period_ms = 1000.0 / self.sample_rate_hz
        if not self.watchdog_ms >= period_ms:
            raise bad("watchdog_ms", f"must be at least one sample period ({period_ms:g} ms)")
        if not 0.0 < self.v_limit <= 24.0:
            raise bad("v_limit", "must be > 0 and <= 24 V (the amplifier's limit, which the rig enforces)")
        if not self.watchdog_ms <= 1000.0:
            raise bad("watchdog_ms", "must be <= 1000 ms (a longer watchdog would leave the motors driven "
                                     "long after the host is gone)")
        for key in ("status_period_ms", "heartbeat_period_ms"):
            if not getattr(self, key) >= period_ms:
                raise bad(key, f"must be at least one sample period ({period_ms:g} ms)")
        if self.elevation_sign not in (-1, 1):
            raise bad("elevation_sign", "must be -1 or 1")
        if not 0.0 <= self.limit_margin_deg <= 10.0:
            raise bad("limit_margin_deg", "must be from 0 to 10 deg")
        if not 1 <= self.log_flush_rows <= 1_000_000:
            raise bad("log_flush_rows", "must be from 1 to 1000000")
        if not 100.0 <= self.encoder_max_rate_deg_s <= 1e6:
            raise bad("encoder_max_rate_deg_s", "must be from 100 to 1e6 deg/s (the beam moves up to a few hundred)")
        if not self.overcurrent_a > 0:
            raise bad("overcurrent_a", "must be > 0 A")
        if not self.overcurrent_ms >= period_ms:
            raise bad("overcurrent_ms", f"must be at least one sample period ({period_ms:g} ms)")
        if not self.motor_resistance_ohm > 0:
            raise bad("motor_resistance_ohm", "must be > 0 ohm")
        if not 0 <= self.encoder_silent_samples <= 100_000:
            raise bad("encoder_silent_samples", "must be from 0 (never) to 100000")
        if self.core not in FIRMWARE_CORES:
            raise bad("core", 'must be "python", "c" or "auto"')
        return self


@dataclass(frozen=True)
class RigSetup:
    """Everything one virtual rig is built from."""
    params: RigParams
    firmware: FirmwareConfig
    injection: Injection


def load_rig_config(path: str | Path | None) -> RigSetup:
    """The rig a TOML file describes; ``None`` gives the default rig (Quanser parameters, default firmware)."""
    if path is None:
        return RigSetup(validate(RigParams()), FirmwareConfig(), Injection.none())
    path = Path(path)
    params = load_rig_file(path)  # file, TOML, table names and [rig] errors, one line each
    doc = read_toml(path, RigConfigError, "rig file")
    firmware = FirmwareConfig.from_table(doc.get("firmware"), where=f"{path}: [firmware]")
    try:
        injection = Injection.from_document(doc, str(path))
    except InjectionError as exc:
        raise RigConfigError(str(exc)) from None
    return RigSetup(params, firmware, injection)
