"""Operate a running flight: set-points, gains and controller switches through a control channel.

A room above the runtime: the runner starts it when ``[operate] enabled`` (or ``--operate``) and
hands the loop its slot (heli_hil.handover); nothing in the runtime imports it otherwise.
``heli-hil ctl`` (heli_hil.operate.ctl) is its client; docs/operate.md is its manual.  The package
imports nothing itself: a client (ctl, the scope's server process) loads its own few modules, not
the channel and the controllers behind it (the runner imports ``heli_hil.operate.channel``).
"""
