"""The rig's description and physics: what both sides of the wire know of the helicopter.

``params``: one rig's parameters (``RigParams``), the rig file's reader, the linear model's
coefficients and the rig's authority (what the host designs from); ``models``: the plant models
(the reference implementation); ``compiled``: the same models compiled (``csrc/heli_plant.c``,
and the batch's vector lanes, ``csrc/hp_lanes.c``), what the virtual rig steps; ``cbuild``: the project's build of its C through cffi (the plant's and
the firmware core's); ``recorded``: a recorded run's CSV logs read back, checked (the plot, compare,
replay and identification read them so).  Imports neither the host (``heli_hil``) nor the virtual rig (``firmware_sim``):
a host flying a real rig needs this package, not the simulator.
"""
