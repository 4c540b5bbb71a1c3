"""``heli-rig identify``: grey-box identification of a rig's parameters from its recorded flights.

    heli-rig identify --input RUN.csv [--input RUN2.csv ...] [--model NAME] [--config START.toml]
                      [--free PARAM,...] [--validate HELD_OUT.csv] --out RIG.toml [--report DIR]

The method (docs/identify.md has the reasoning and the figures):

* Data.  Any CSV with the columns ``t, elevation, pitch, travel, v_front, v_back`` (a
  ``telemetry.csv`` as ``heli-hil run`` writes it: the voltages of row ``i`` act from ``t[i]`` to
  ``t[i+1]``, the rig's zero-order hold).  Rows within 2 deg of an end stop (the beam on its
  table before take-off, a pitch stop) are left out: an inelastic stop says nothing about the
  parameters.  The logged ``*_rate`` columns (causally filtered, they lag) are not used.
* Short segments (multiple shooting).  The usable rows are cut into segments of ``--segment``
  seconds (default 2 s), each replayed from its own initial state: an open-loop replay of a
  whole flight drifts off on any error (pitch and travel are double integrators), a segment
  only so far.  The rotors' lagged voltages at a segment's start follow from the voltage record
  and the rotor time constant alone; the six mechanical states (angles, rates) are estimated
  with the parameters, starting from a local cubic fit to the measured angles (+-40 ms).
* The fit, in two passes of ``scipy.optimize.least_squares`` (trust-region reflective, bounds
  from physics) on the predicted minus measured angles (rad) of every segment at up to 100 Hz,
  in normalised parameters (each divided by its start value or a floor).  Pass 1: 0.5 s
  segments from the measured states, the strong effects only (thrust, gravity, inertia, rotor
  lag): robust from a start 25 % off.  Pass 2: the full segments and every free parameter, each
  segment's initial state re-fitted for every parameter vector tried (variable projection:
  batched Gauss-Newton, six unknowns a segment) and the Jacobian the projected one.
  Jacobians are forward differences with every column simulated at once: the segments under the
  perturbed parameter sets are replayed in one call to the compiled plant the rig steps
  (``heli_plant.compiled.Trials``; tested equal to the reference ``heli_plant.models`` to rounding).
* Uncertainty.  From the Jacobian at the optimum, the segments' states eliminated (a Schur
  complement): covariance ``s^2 (J^T J)^-1``, ``s^2`` the residual variance times the residuals'
  integrated autocorrelation time (rows of one segment are not independent).
* Identifiability.  A parameter is *not identifiable from these runs* when its 1-sigma
  uncertainty would exceed ``REL_LIMIT`` (20 %) of its value (or of its floor, for one near 0)
  were the replay's error no smaller than the encoders' quantisation: the Jacobian is near
  singular in its direction.  Judged at the start of pass 2 and at its optimum.  Such
  parameters are named with what they trade off against, held at their start values (one at a
  time, the least certain first, so a trade-off within a group holds only as many as it must)
  and the rest fitted again; the rig file's comment block names them.
* Scale.  Motion fixes torques only relative to inertias: multiplying every thrust gain, the
  gravity term, every inertia and every friction coefficient of ``full`` by one factor leaves
  every trajectory unchanged.  One of them must come from outside the flight: by default the
  pitch inertia ``j_p = (m_f + m_b) l_h^2`` (rotor assemblies weighed, arm measured) is held
  at the start file's value; ``--free +j_p,-kf_front`` moves the anchor to a thrust-stand figure.

Parameters are those of the model's equations, not the rig file's raw fields: for ``full``
the two rotors' thrust gains, the lumped gravity torque ``t_g``, the inertias, friction,
rotor lag and encoder offsets; the rig file written maps them back (geometry ``l_a, l_h``
and ``g`` held) so that ``heli-hil run``, its controller designs and ``heli-rig`` read it as
it is.  ``brentari``: its nine coefficients, the back rotor's thrust relative to the front's
and the encoder offsets.
"""
from __future__ import annotations

from .batch import Batch, make_batch
from .cli import add_arguments, run_cli
from .fit import Problem, fit, jacobians, make_problem, project_states, residuals
from .procedure import Outcome, identify
from .report import rig_toml
from .runs import AXES, REQUIRED, IdentifyError, Run, read_run
from .specs import SPECS, ModelSpec, parse_free, spec_for
from .uncertainty import unidentifiable

__all__ = ["AXES", "REQUIRED", "SPECS", "Batch", "IdentifyError", "ModelSpec", "Outcome", "Problem", "Run",
           "add_arguments", "fit", "identify", "jacobians", "make_batch", "make_problem", "parse_free",
           "project_states", "read_run", "residuals", "rig_toml", "run_cli", "spec_for", "unidentifiable"]
