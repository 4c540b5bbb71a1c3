"""The virtual rig: what the 3-DOF helicopter's microcontroller does, around its physics (heli_plant).

The firmware's rules (Python, and the C core through cffi), the rig process on a bus, the plant link
for processor-in-the-loop, fault and disturbance injection, replay and identification.  Knows the
physics and the firmware's rules, never the host.
"""
