"""Operate a running flight: set-points, gains and controller switches through a control channel.

A room above the runtime: the runner starts it when ``[operate] enabled`` (or ``--operate``) and
hands the loop its slot (heli_hil.handover); nothing in the runtime imports it otherwise.
``heli-hil ctl`` (heli_hil.operate.ctl) is its client; docs/operate.md is its manual.
"""
from .channel import ControlChannel, start_operate

__all__ = ["ControlChannel", "start_operate"]
