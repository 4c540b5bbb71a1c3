"""The virtual rig: physics of the 3-DOF helicopter and what its microcontroller does.

Knows physics and the firmware's rules, never the host.
"""
