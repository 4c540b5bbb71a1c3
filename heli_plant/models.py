"""Plant models of the 3-DOF helicopter, selectable by name (``RigParams.model``): the reference.

What the rig steps is these models compiled (``compiled``, csrc/heli_plant.c, the same
arithmetic in C), which the tests hold to these classes step for step; ``make_plant`` gives the
compiled one wherever it builds and one of these where it cannot.

Every model takes absolute motor voltages (V) and integrates with one shared
fixed-step RK4 (``params.substeps`` sub-steps per call of ``step``).  State
vector ``x = [eps, rho, lam, deps, drho, dlam, ...]`` (extra states, such as
rotor lag, follow); ``angles`` and ``rates`` are the first six.  Disturbances
enter as angular accelerations (rad/s^2) on elevation and pitch, the seed
paper's D_eps and D_rho.

Fault hooks every model honours (``firmware_sim.injection`` sets them):
``thrust_front`` / ``thrust_back`` multiply each rotor's thrust (default the rig's kf_front_scale / kf_back_scale),
``extra_viscous`` / ``extra_coulomb`` add friction torques per axis
(elevation, pitch, travel; N m s and N m; default zeros).  Torques are turned
into accelerations with each model's own inertias.

Models:

* ``paper-linear``: eqs. 5-7 about hover; no stops, no saturation.
* ``quanser-nonlinear``: Quanser's simple nonlinear model; end stops and
  voltage saturation (the rig's hard limits, not its dynamics).
* ``full``: Lagrangian model with damping, Coulomb friction, rotor lag,
  end stops and voltage saturation (see ``Full``).
* ``brentari``: the identified benchmark of Brentari et al. 2018 with its
  quadratic, asymmetric voltage-to-force map; a pendulum about eps = 0.
"""
from __future__ import annotations

import math

from .params import PLANT_CORES, RigParams, linear_coefficients, validate

_sin = math.sin
_cos = math.cos
_tanh = math.tanh


class PlantError(ValueError):
    """An input or state no physical rig can have (NaN voltage, infinite state)."""


class PlantCommon:
    """What the reference ``Plant`` and the compiled ``compiled.CompiledPlant`` share, written once
    against the state each keeps in ``_x`` (a list here, the C struct's array there): the angles and
    rates it reads, where the beam rests, and the checks of a reset and of the rotors' start."""

    name = "base"
    n_states = 6
    has_stops = False      # elevation/pitch end stops (inelastic)
    _x: list
    params: RigParams
    _emin: float
    _emax: float
    _plim: float

    @property
    def angles(self) -> tuple[float, float, float]:
        x = self._x
        return x[0], x[1], x[2]

    @property
    def rates(self) -> tuple[float, float, float]:
        x = self._x
        return x[3], x[4], x[5]

    def rest_elevation(self) -> float:
        """Where the beam is when nothing drives it: the lower stop for models with stops, else 0."""
        return self._emin if self.has_stops else 0.0

    def _reset_angles(self, elevation: float | None, pitch: float, travel: float) -> tuple[float, float, float]:
        """The angles a reset puts the beam at (rad), checked: finite, and inside the stops where it has them."""
        eps = self.rest_elevation() if elevation is None else float(elevation)
        rho, lam = float(pitch), float(travel)
        for name, v in (("elevation", eps), ("pitch", rho), ("travel", lam)):
            if not math.isfinite(v):
                raise PlantError(f"{self.name}: reset {name} is not finite ({v!r})")
        if self.has_stops:
            p = self.params
            if not self._emin - 1e-12 <= eps <= self._emax + 1e-12:
                raise PlantError(f"{self.name}: reset elevation {math.degrees(eps):.2f} deg is outside the "
                                 f"stops [{p.elevation_min_deg}, {p.elevation_max_deg}] deg")
            if abs(rho) > self._plim + 1e-12:
                raise PlantError(f"{self.name}: reset pitch {math.degrees(rho):.2f} deg is outside the "
                                 f"stops +-{p.pitch_limit_deg} deg")
        return eps, rho, lam

    def set_rotor_voltages(self, v_front: float, v_back: float) -> None:
        """Start lagged rotors at these effective voltages (e.g. hover: no spin-up sag); no-op without lag."""
        if self.n_states >= 8:
            vm = self.params.v_max
            for name, v in (("front", v_front), ("back", v_back)):
                if not math.isfinite(v):
                    raise PlantError(f"{self.name}: {name} rotor voltage is not finite ({v!r})")
            x = self._x
            x[6] = max(-vm, min(vm, float(v_front)))
            x[7] = max(-vm, min(vm, float(v_back)))


class Plant(PlantCommon):
    """Base class: the one fixed-step RK4 on ``derivatives``; subclasses give the physics."""

    core = "python"        # the reference implementation (compiled.CompiledPlant: "c")
    saturates = False      # clamp voltages to +-v_max

    def __init__(self, params: RigParams) -> None:
        self.params = validate(params)
        p = self.params
        self._n = p.substeps
        self._vmax = p.v_max
        self._emin, self._emax, self._plim = p.elevation_min, p.elevation_max, p.pitch_limit
        # Fault hooks (firmware_sim.injection sets them; defaults: healthy rig).
        self.thrust_front = p.kf_front_scale   # the rig's own per-rotor thrust (1.0 each unless drawn)
        self.thrust_back = p.kf_back_scale
        self.extra_viscous = (0.0, 0.0, 0.0)
        self.extra_coulomb = (0.0, 0.0, 0.0)
        self._fric_key = None
        self._h = -1.0
        self._fric_on = False
        # per axis (elevation, pitch, travel): viscous, coulomb, 1/smoothing width
        self._mu = (0.0, 0.0, 0.0)
        self._cc = (0.0, 0.0, 0.0)
        self._iw = (0.0, 0.0, 0.0)
        self.state = [0.0] * self.n_states
        self.t = 0.0
        self.reset()

    # -- what a subclass provides ------------------------------------------------
    def derivatives(self, x: list[float], v_front: float, v_back: float,
                    d_eps: float, d_rho: float) -> list[float]:
        raise NotImplementedError

    def base_friction(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The model's own (viscous, coulomb) per axis, N m s and N m; faults add to these."""
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)

    def axis_inertias(self) -> tuple[float, float, float]:
        """Inertias (kg m^2) about hover, used to keep the smoothed Coulomb term stable under RK4."""
        p = self.params
        return p.j_e, p.j_p, p.j_t

    # -- the common part ---------------------------------------------------------------
    @property
    def _x(self) -> list[float]:
        return self.state

    def reset(self, elevation: float | None = None, pitch: float = 0.0, travel: float = 0.0) -> None:
        """Put the beam at rest at the given angles (rad); extra states (rotor lag) at zero."""
        eps, rho, lam = self._reset_angles(elevation, pitch, travel)
        self.state = [eps, rho, lam] + [0.0] * (self.n_states - 3)
        self.t = 0.0

    def _refresh_friction(self, h: float) -> None:
        """Totals of model and fault friction, and the Coulomb smoothing width for sub-step ``h``.

        Coulomb friction is c*tanh(v/w).  Its slope c/w at v = 0 is a stiff
        damping term; RK4 is stable for h*c/(w*J) below ~2.7, so w is widened
        to at least c*h/J (and never below params.friction_smoothing).
        """
        xv, xc = self.extra_viscous, self.extra_coulomb
        bv, bc = self.base_friction()
        inert = self.axis_inertias()
        w0 = self.params.friction_smoothing
        mu, cc, iw = [], [], []
        for i in range(3):
            m = bv[i] + float(xv[i])
            c = bc[i] + float(xc[i])
            w = max(w0, c * h / inert[i])
            mu.append(m)
            cc.append(c)
            iw.append(1.0 / w)
        self._mu, self._cc, self._iw = tuple(mu), tuple(cc), tuple(iw)
        self._fric_on = any(mu) or any(cc)
        self._fric_key = (tuple(xv), tuple(xc))
        self._h = h

    def step(self, v_front: float, v_back: float, dt: float,
             d_eps: float = 0.0, d_rho: float = 0.0) -> None:
        """Advance by ``dt`` seconds holding the voltages (zero-order hold)."""
        if not (math.isfinite(v_front) and math.isfinite(v_back)):
            raise PlantError(f"{self.name}: motor voltage is not finite (front {v_front!r}, back {v_back!r})")
        if not (math.isfinite(d_eps) and math.isfinite(d_rho)):
            raise PlantError(f"{self.name}: disturbance is not finite ({d_eps!r}, {d_rho!r})")
        if not dt > 0:
            raise PlantError(f"{self.name}: time step must be > 0, got {dt!r}")
        x = self.state
        s = sum(x)
        if s - s != 0.0:   # NaN or infinity: the stops below would hide it
            raise PlantError(f"{self.name}: state is not finite ({', '.join(f'{v:.6g}' for v in x)})")
        n = self._n
        h = dt / n
        key = self._fric_key
        if h != self._h or key is None or key[0] != self.extra_viscous or key[1] != self.extra_coulomb:
            self._refresh_friction(h)
        if self.saturates:
            vm = self._vmax
            v_front = vm if v_front > vm else (-vm if v_front < -vm else v_front)
            v_back = vm if v_back > vm else (-vm if v_back < -vm else v_back)
        hh = 0.5 * h
        h6 = h / 6.0
        f = self.derivatives
        stops = self.has_stops
        for _ in range(n):
            k1 = f(x, v_front, v_back, d_eps, d_rho)
            k2 = f([a + hh * b for a, b in zip(x, k1)], v_front, v_back, d_eps, d_rho)
            k3 = f([a + hh * b for a, b in zip(x, k2)], v_front, v_back, d_eps, d_rho)
            k4 = f([a + h * b for a, b in zip(x, k3)], v_front, v_back, d_eps, d_rho)
            x = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
            if stops:
                self._apply_stops(x)
        s = sum(x)
        if s - s != 0.0:   # NaN or infinity anywhere in the state
            raise PlantError(f"{self.name}: state diverged ({', '.join(f'{v:.6g}' for v in x)})")
        self.state = x
        self.t += dt

    def _apply_stops(self, x: list[float]) -> None:
        """Inelastic end stops: clamp the angle, zero the velocity *into* the stop (it may leave freely)."""
        e = x[0]
        if e < self._emin:
            x[0] = self._emin
            if x[3] < 0.0:
                x[3] = 0.0
        elif e > self._emax:
            x[0] = self._emax
            if x[3] > 0.0:
                x[3] = 0.0
        r = x[1]
        lim = self._plim
        if r < -lim:
            x[1] = -lim
            if x[4] < 0.0:
                x[4] = 0.0
        elif r > lim:
            x[1] = lim
            if x[4] > 0.0:
                x[4] = 0.0

    def _friction(self, de: float, dr: float, dl: float) -> tuple[float, float, float]:
        """Friction torques (N m) on elevation, pitch, travel at these rates (smoothed Coulomb)."""
        mu, cc, iw = self._mu, self._cc, self._iw
        return (-mu[0] * de - cc[0] * _tanh(de * iw[0]),
                -mu[1] * dr - cc[1] * _tanh(dr * iw[1]),
                -mu[2] * dl - cc[2] * _tanh(dl * iw[2]))


class PaperLinear(Plant):
    """The seed paper's eqs. 5-7 about hover: eps'' = b1 (Vs - 2 V_op), rho'' = b2 Vd, lam'' = b3 rho.

    Thrust factors scale each rotor's (absolute) voltage, i.e. its thrust.
    Extra friction is divided by the inertias the coefficients are built on
    (b1's, b2's and b3's denominators).
    """

    name = "paper-linear"

    def __init__(self, params: RigParams) -> None:
        self.lin = linear_coefficients(params)
        p = params
        self._inertia = (p.m_w * p.l_w ** 2 + 2 * p.m_f * p.l_a ** 2,
                         2 * p.m_f * p.l_h ** 2,
                         p.m_w * p.l_w ** 2 + 2 * p.m_f * p.l_h ** 2 + 2 * p.m_f * p.l_a ** 2)
        super().__init__(params)

    def axis_inertias(self):
        return self._inertia

    def derivatives(self, x, v_front, v_back, d_eps, d_rho):
        c = self.lin
        vf = self.thrust_front * v_front
        vb = self.thrust_back * v_back
        dde = c.b1 * (vf + vb - 2.0 * c.v_op) + d_eps
        ddr = c.b2 * (vf - vb) + d_rho
        ddl = c.b3 * x[1]
        if self._fric_on:
            fe, fr, fl = self._friction(x[3], x[4], x[5])
            j = self._inertia
            dde += fe / j[0]
            ddr += fr / j[1]
            ddl += fl / j[2]
        return [x[3], x[4], x[5], dde, ddr, ddl]


class QuanserNonlinear(Plant):
    """Quanser's simple nonlinear model (rig-facts "Nonlinear models" 1).

    J_e eps'' = Kf L_a Vs cos(rho) - T_g,  T_g = g (L_w m_w - L_a m_f - L_a m_b)
    J_p rho'' = Kf L_h Vd
    J_t lam'' = -Kf L_a Vs sin(rho)
    T_g = 2 Kf L_a V_op exactly, so it hovers at linear_coefficients().v_op.
    """

    name = "quanser-nonlinear"
    has_stops = True
    saturates = True

    def __init__(self, params: RigParams) -> None:
        p = params
        self._ke = p.kf * p.l_a / p.j_e
        self._kp = p.kf * p.l_h / p.j_p
        self._kt = p.kf * p.l_a / p.j_t
        self._ge = p.g * (p.l_w * p.m_w - p.l_a * p.m_f - p.l_a * p.m_b) / p.j_e
        self._ij = (1.0 / p.j_e, 1.0 / p.j_p, 1.0 / p.j_t)
        super().__init__(params)

    def derivatives(self, x, v_front, v_back, d_eps, d_rho):
        vf = self.thrust_front * v_front
        vb = self.thrust_back * v_back
        vs = vf + vb
        r = x[1]
        dde = self._ke * vs * _cos(r) - self._ge + d_eps
        ddr = self._kp * (vf - vb) + d_rho
        ddl = -self._kt * vs * _sin(r)
        if self._fric_on:
            fe, fr, fl = self._friction(x[3], x[4], x[5])
            ij = self._ij
            dde += fe * ij[0]
            ddr += fr * ij[1]
            ddl += fl * ij[2]
        return [x[3], x[4], x[5], dde, ddr, ddl]


class Full(Plant):
    """The Lagrangian model with damping (rig-facts "Nonlinear models" 2), plus rig effects.

    Symbol mapping from the thesis code to RigParams:
      thesis l_h (elevation axis to body)  -> l_a
      thesis l_p (pitch axis to motor)     -> l_h
      thesis m_c, l_c (counterweight)      -> m_w, l_w
      thesis 2 m_p (both rotors)           -> M = m_f + m_b
    so  J_rho = M l_h^2,  J_eps(rho) = m_w l_w^2 + M (l_a^2 + l_h^2 sin^2 rho) = A + J_rho sin^2 rho,
        J_lam(eps, rho) = A cos^2 eps + J_rho (sin^2 rho sin^2 eps + cos^2 rho),  A = m_w l_w^2 + M l_a^2.

    Derivation.  Kinetic energy T = 1/2 (J_rho rho'^2 + J_eps(rho) eps'^2 + J_lam(eps, rho) lam'^2),
    potential V = T_g sin(eps).  Euler-Lagrange gives
      J_rho rho''  = Q_rho + 1/2 dJ_eps/drho eps'^2 + 1/2 dJ_lam/drho lam'^2
                   = Q_rho + J_rho sin rho cos rho (eps'^2 - cos^2 eps lam'^2)        (the thesis' pitch eq.)
      J_eps eps''  = Q_eps - T_g cos eps - dJ_eps/drho rho' eps' + 1/2 dJ_lam/deps lam'^2
                   = Q_eps - T_g cos eps - 2 J_rho sin rho cos rho rho' eps'
                     - sin eps cos eps (A - J_rho sin^2 rho) lam'^2
      J_lam lam''  = Q_lam - (dJ_lam/deps eps' + dJ_lam/drho rho') lam'
    The thesis drops the velocity-product terms (dJ/dt q') and writes J_eps for
    (A - J_rho sin^2 rho) in the centrifugal term; we keep the exact
    Euler-Lagrange form so that with damping off the energy T + V is conserved
    (tested), and it reduces to the thesis' equations at rho' = 0, rho = 0.

    Sign fixes.  (1) Gravity: the thesis has +g (m_c l_c - 2 m_p l_h) cos eps,
    i.e. the counterweight lifts the body; with Quanser's numbers that needs a
    *negative* hover voltage (-7.45 V), while the real rig hovers at +7.5 V and
    Quanser's simple model writes -T_g with the same T_g = g (L_w m_w - L_a M).
    We follow Quanser (the net moment pulls the body down: -T_g cos eps), so
    T_g = 2 Kf l_a V_op exactly and the body rests on the table at zero input.
    (2) Travel: the thesis has +Kf l_h Vs cos eps sin rho; we use the minus of
    Quanser's travel equation and of b3 (rig-facts), so that this model
    linearises to paper-linear.

    Generalised forces with effective rotor voltages u_f, u_b (rotor lag
    u' = (v - u)/tau, saturation +-v_max before the lag; thrust factors after):
      Q_rho = Kf l_h (u_f - u_b) + friction,  Q_eps = Kf l_a (u_f + u_b) cos rho + friction,
      Q_lam = -Kf l_a (u_f + u_b) cos eps sin rho + friction.
    Linearised at eps = rho = 0, u = V_op: eps'' = b1 dVs, rho'' = b2 Vd, lam'' = b3 rho.
    m_f != m_b would also put a gravity torque on pitch; it is ignored (the
    default rig is balanced and linear_coefficients assumes m_f for both).
    """

    name = "full"
    has_stops = True
    saturates = True

    def __init__(self, params: RigParams) -> None:
        p = params
        M = p.m_f + p.m_b
        self._jr = M * p.l_h ** 2
        self._a = p.m_w * p.l_w ** 2 + M * p.l_a ** 2
        self._tg = p.g * (p.l_w * p.m_w - p.l_a * M)
        self._kh = p.kf * p.l_h
        self._ka = p.kf * p.l_a
        self._lag = p.rotor_tau > 0.0
        self._itau = 1.0 / p.rotor_tau if self._lag else 0.0
        self.n_states = 8 if self._lag else 6
        super().__init__(params)

    def base_friction(self):
        p = self.params
        return (p.mu_e, p.mu_p, p.mu_t), (p.coulomb_e, p.coulomb_p, p.coulomb_t)

    def axis_inertias(self):
        return self._a, self._jr, self._a + self._jr

    def energy(self, x: list[float] | None = None) -> float:
        """Mechanical energy T + V (J) of the Lagrangian (zero at eps = 0, at rest)."""
        eps, rho, _, de, dr, dl = (self.state if x is None else x)[:6]
        se, ce, sr, cr = _sin(eps), _cos(eps), _sin(rho), _cos(rho)
        jr, a = self._jr, self._a
        je = a + jr * sr * sr
        jl = a * ce * ce + jr * (sr * sr * se * se + cr * cr)
        return 0.5 * (jr * dr * dr + je * de * de + jl * dl * dl) + self._tg * se

    def derivatives(self, x, v_front, v_back, d_eps, d_rho):
        eps = x[0]
        rho = x[1]
        de = x[3]
        dr = x[4]
        dl = x[5]
        if self._lag:
            uf = x[6]
            ub = x[7]
            it = self._itau
            duf = (v_front - uf) * it
            dub = (v_back - ub) * it
        else:
            uf = v_front
            ub = v_back
        uf *= self.thrust_front
        ub *= self.thrust_back
        vs = uf + ub
        se = _sin(eps)
        ce = _cos(eps)
        sr = _sin(rho)
        cr = _cos(rho)
        jr = self._jr
        a = self._a
        sr2 = sr * sr
        src = sr * cr
        ce2 = ce * ce
        sce = se * ce
        dl2 = dl * dl
        je = a + jr * sr2
        jl = a * ce2 + jr * (sr2 * se * se + cr * cr)
        q_r = self._kh * (uf - ub)
        q_e = self._ka * vs * cr - self._tg * ce
        q_l = -self._ka * vs * ce * sr
        if self._fric_on:
            mu, cc, iw = self._mu, self._cc, self._iw
            q_e -= mu[0] * de + cc[0] * _tanh(de * iw[0])
            q_r -= mu[1] * dr + cc[1] * _tanh(dr * iw[1])
            q_l -= mu[2] * dl + cc[2] * _tanh(dl * iw[2])
        ddr = q_r / jr + src * (de * de - ce2 * dl2) + d_rho
        dde = (q_e - 2.0 * jr * src * dr * de - sce * (a - jr * sr2) * dl2) / je + d_eps
        # dJ_lam/deps = -2 sce (A - J_rho sr2), dJ_lam/drho = -2 J_rho src ce2
        ddl = (q_l + 2.0 * (sce * (a - jr * sr2) * de + jr * src * ce2 * dr) * dl) / jl
        if self._lag:
            return [de, dr, dl, dde, ddr, ddl, duf, dub]
        return [de, dr, dl, dde, ddr, ddl]

    @property
    def rotor_voltages(self) -> tuple[float, float]:
        """Effective (lagged) motor voltages; without lag, 0, 0 (the inputs act at once)."""
        return (self.state[6], self.state[7]) if self._lag else (0.0, 0.0)


def brentari_force(v: float) -> float:
    """Brentari et al.'s voltage-to-force map (scaled): quadratic near zero, weaker in reverse.

    f = 0.0278 v^2 (0 <= v <= 2), 0.111 v - 0.111 (v > 2; continuous at 2),
    f = -0.0121 v^2 (-1 <= v < 0); below -1 V the paper gives nothing: we
    continue it linearly with the slope at -1 V (0.0242 per V).
    """
    if v >= 0.0:
        return 0.0278 * v * v if v <= 2.0 else 0.111 * v - 0.111
    if v >= -1.0:
        return -0.0121 * v * v
    return -0.0121 + 0.0242 * (v + 1.0)


class Brentari(Plant):
    """Brentari et al. 2018 identified benchmark (theta = pitch), rig-facts "Nonlinear models" 3.

    lam''   = -c_lam lam' - b_lam cos eps sin theta fs
    eps''   = -(a_eps1 + a_eps2 cos theta) sin eps - c_eps eps' + b_eps cos theta fs
    theta'' = -a_theta cos eps sin theta - c_theta theta' + b_theta fd
    with fs = f(Vf) + f(Vb), fd = f(Vf) - f(Vb) (``brentari_force``; thrust
    factors scale each f).  A lightly damped pendulum about eps = 0: at
    Vf = Vb = V it rests where sin eps = b_eps 2 f(V) / (a_eps1 + a_eps2).  The
    identified model is normalised (no inertias): extra friction torques are
    divided by params.j_e, j_p, j_t.  No end stops: its eps = 0 is the
    pendulum's rest, not the rig encoder's zero.
    """

    name = "brentari"
    saturates = True

    def __init__(self, params: RigParams) -> None:
        p = params
        self._ij = (1.0 / p.j_e, 1.0 / p.j_p, 1.0 / p.j_t)
        super().__init__(params)

    def equilibrium_elevation(self, v: float) -> float:
        """Elevation (rad) where the model rests with both motors at ``v`` volts and theta = 0."""
        b = self.params.brentari
        s = b.b_eps * 2.0 * brentari_force(v) / (b.a_eps1 + b.a_eps2)
        if not -1.0 <= s <= 1.0:
            raise PlantError(f"brentari: no equilibrium at {v!r} V (thrust exceeds the pendulum's restoring torque)")
        return math.asin(s)

    def derivatives(self, x, v_front, v_back, d_eps, d_rho):
        b = self.params.brentari
        ff = self.thrust_front * brentari_force(v_front)
        fb = self.thrust_back * brentari_force(v_back)
        fs = ff + fb
        fd = ff - fb
        eps = x[0]
        th = x[1]
        se = _sin(eps)
        ce = _cos(eps)
        st = _sin(th)
        ct = _cos(th)
        ddl = -b.c_lambda * x[5] - b.b_lambda * ce * st * fs
        dde = -(b.a_eps1 + b.a_eps2 * ct) * se - b.c_eps * x[3] + b.b_eps * ct * fs + d_eps
        ddt = -b.a_theta * ce * st - b.c_theta * x[4] + b.b_theta * fd + d_rho
        if self._fric_on:
            fe, fr, fl = self._friction(x[3], x[4], x[5])
            ij = self._ij
            dde += fe * ij[0]
            ddt += fr * ij[1]
            ddl += fl * ij[2]
        return [x[3], x[4], x[5], dde, ddt, ddl]


MODEL_CLASSES: dict[str, type[Plant]] = {
    PaperLinear.name: PaperLinear,
    QuanserNonlinear.name: QuanserNonlinear,
    Full.name: Full,
    Brentari.name: Brentari,
}


def make_plant(params: RigParams, core: str | None = None):
    """The plant model ``params.model`` names, stepped by the implementation ``core`` names (default the
    rig's ``plant``; params.PLANT_CORES): "auto" the compiled one (``compiled``) where it builds,
    else this module's class of it; ``plant.core`` says which ran ("c" or "python")."""
    core = params.plant if core is None else core
    try:
        cls = MODEL_CLASSES[params.model]
    except KeyError:
        raise PlantError(f"rig model {params.model!r} is not one of {', '.join(sorted(MODEL_CLASSES))}") from None
    if core == "python":
        return cls(params)
    from .compiled import CompiledPlant, make_compiled_or_reference
    if core == "c":
        return CompiledPlant(params)
    if core != "auto":
        raise PlantError(f"plant core {core!r} is not one of {', '.join(PLANT_CORES)}")
    return make_compiled_or_reference(params)
