"""The safety supervisor: independent of the controller, it decides what reaches the motors.

Limits (voltage clamp, slew) shape every command; faults (soft angle or rate
limits crossed, stale encoders, a non-finite command, the rig reporting a
trip or an e-stop) end the flight with a safe stop: zero volts, rig disarmed,
logs flushed, the fault named, exit 1.
"""
from __future__ import annotations

import math

from drivers import protocol as P

from .config import SafetyConfig


class Fault(Exception):
    """A reason to stop: ``kind`` is a short machine name, ``detail`` the one line a person reads."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


class Supervisor:
    __slots__ = ("cfg", "dt", "v_front", "v_back", "stale", "clamped_ticks", "slewed_ticks", "_max_step")

    def __init__(self, cfg: SafetyConfig, dt: float) -> None:
        self.cfg = cfg
        self.dt = dt
        self.v_front = 0.0
        self.v_back = 0.0
        self.stale = 0
        self.clamped_ticks = 0
        self.slewed_ticks = 0
        self._max_step = cfg.slew_v_per_s * dt

    def check_sample(self, new_sample: bool) -> None:
        """Count ticks without a fresh encoder sample; too many in a row is a fault."""
        if new_sample:
            self.stale = 0
            return
        self.stale += 1
        if self.stale >= self.cfg.stale_ticks:
            raise Fault("stale_encoder", f"no new encoder sample for {self.stale} ticks "
                                         f"({self.stale * self.dt * 1e3:.0f} ms)")

    def check_state(self, eps: float, rho: float, eps_d: float, rho_d: float, lam_d: float) -> None:
        c = self.cfg
        if not c.elevation_min <= eps <= c.elevation_max:
            raise Fault("elevation_limit", f"elevation {math.degrees(eps):.1f} deg outside "
                                           f"[{math.degrees(c.elevation_min):.1f}, {math.degrees(c.elevation_max):.1f}]")
        if abs(rho) > c.pitch_limit:
            raise Fault("pitch_limit", f"pitch {math.degrees(rho):.1f} deg beyond +-{math.degrees(c.pitch_limit):.1f}")
        if abs(eps_d) > c.elevation_rate_limit:
            raise Fault("elevation_rate_limit", f"elevation rate {math.degrees(eps_d):.0f} deg/s beyond "
                                                f"+-{math.degrees(c.elevation_rate_limit):.0f}")
        if abs(rho_d) > c.pitch_rate_limit:
            raise Fault("pitch_rate_limit", f"pitch rate {math.degrees(rho_d):.0f} deg/s beyond "
                                            f"+-{math.degrees(c.pitch_rate_limit):.0f}")
        if abs(lam_d) > c.travel_rate_limit:
            raise Fault("travel_rate_limit", f"travel rate {math.degrees(lam_d):.0f} deg/s beyond "
                                             f"+-{math.degrees(c.travel_rate_limit):.0f}")

    def check_rig(self, flags: int, fault: int, status_age: int = 0, status_timeout: int = 1 << 30) -> None:
        """In flight: the rig must say it is armed, say so regularly, and report no trip or fault."""
        if status_age > status_timeout:
            raise Fault("rig_status_lost", f"no RigStatus from the rig for {status_age} ticks "
                                           f"({status_age * self.dt * 1e3:.0f} ms)")
        if flags & P.FLAG_ESTOP:
            raise Fault("rig_estop", "the rig reports its emergency stop latched")
        if flags & P.FLAG_WATCHDOG:
            raise Fault("rig_watchdog", "the rig's watchdog tripped (commands stopped reaching it)")
        if fault != P.FAULT_NONE and fault != P.FAULT_WATCHDOG and fault != P.FAULT_ESTOP:
            raise Fault("rig_fault", f"the rig reports fault {P.FAULT_NAMES.get(fault, fault)}")
        if not flags & P.FLAG_ARMED:
            raise Fault("rig_disarmed", "the rig disarmed itself or was disarmed by another node mid-flight")

    def command(self, v_front: float, v_back: float) -> tuple[float, float]:
        """The controller's voltages made safe: finite, clamped, slew-limited."""
        if not (math.isfinite(v_front) and math.isfinite(v_back)):
            raise Fault("nonfinite_command", f"controller output front {v_front!r} V, back {v_back!r} V")
        vmax = self.cfg.v_max
        clamped = False
        if v_front > vmax:
            v_front, clamped = vmax, True
        elif v_front < -vmax:
            v_front, clamped = -vmax, True
        if v_back > vmax:
            v_back, clamped = vmax, True
        elif v_back < -vmax:
            v_back, clamped = -vmax, True
        if clamped:
            self.clamped_ticks += 1
        step = self._max_step
        slewed = False
        d = v_front - self.v_front
        if d > step:
            v_front, slewed = self.v_front + step, True
        elif d < -step:
            v_front, slewed = self.v_front - step, True
        d = v_back - self.v_back
        if d > step:
            v_back, slewed = self.v_back + step, True
        elif d < -step:
            v_back, slewed = self.v_back - step, True
        if slewed:
            self.slewed_ticks += 1
        self.v_front = v_front
        self.v_back = v_back
        return v_front, v_back
