"""Parameters: everything a user may set, sweep, vmap or differentiate, as one flat NamedTuple.

Defaults follow the docs page "The model and the paper", docs/model.md (the paper, with the gaps
it leaves filled and documented). The names are the ones accepted by ``ukjax simulate --set NAME=VALUE``, gains files
and sweep specs.
"""
from __future__ import annotations

import math
from typing import NamedTuple


class Params(NamedTuple):
    # --- plant (nominal values are what the controller knows) ---
    m: float = 60.0        # nominal mass m_bar [kg]; the true mass is m + dm sin(t)
    dm: float = 0.5        # amplitude of the true mass variation m_tilde [kg] (Sec. IV)
    I: float = 2.0         # moment of inertia about the centre [kg m^2]
    L: float = 0.3         # wheel-to-centre distance [m]
    T1: float = 1.5        # motor force per volt [N/V] (eq. 4; not given by the paper)
    T2: float = 38.0       # motor damping [N s/m] (eq. 4; not given by the paper)
    dT1: float = 0.0       # relative error of the true T1: T1_true = T1 (1 + dT1) [-]
    dT2: float = 0.0       # relative error of the true T2: T2_true = T2 (1 + dT2) [-]
    fx: float = 0.0        # constant external force on X [N]
    fy: float = 0.0        # constant external force on Y [N]
    ftheta: float = 0.0    # constant external torque on theta [N m]
    # --- adaptive robust control (ARC) ---
    Omega: float = 1.4     # Omega = Omega * I (eq. 20), positive [-]
    k_c: float = 8.0       # feedback gain of tau2 (eq. 22) [1/s]
    eps: float = 1e-3      # boundary layer of tau3 (eq. 28) [-]
    k_a: float = 2.0       # adaptation gain (eq. 29) [-]
    k_b: float = 0.1       # leakage (eq. 29) [1/s]
    lam: float = 4.0       # servo-constraint stabilisation c = xd_dot - lam (x - x_d) [1/s]
    alpha0: float = 0.15   # initial adaptive parameter alpha_tilde(0) [-]
    # --- PID baseline, tau = M_bar (Kp e + Ki int e + Kd e_dot) ---
    # defaults: the best PID on the circle under the objective J whose RMS wheel voltages stay
    # within the paper's PID column of Table 2 (ukjax/pid_tuning.py; python -m ukjax.app.pid_tuning)
    Kp: float = 121.6      # [1/s^2]
    Ki: float = 785.8      # [1/s^3]
    Kd: float = 24.32      # [1/s]
    # --- hardware (issue 10): actuator limit and sensor noise ---
    U_max: float = math.inf  # per-wheel voltage limit [V]; inf: no limit (JSON: null)
    noise_q: float = 0.0   # std of the measured X, Y [m] and theta [rad] noise (sampled control only)
    noise_v: float = 0.0   # std of the measured velocity noise [m/s, rad/s] (sampled control only)
    noise_seed: float = 0.0  # integer seed of the measurement noise (a sweep axis like any other)
    # --- metrics ---
    t_s: float = 2.0       # settling time after which e_max and e_ss_rms are taken [s]
    settle_band: float = 1e-3  # ||e|| band of the settling time t_settle and the overshoot [m]
    # --- initial state (defaults depend on the trajectory, see initial_state_defaults) ---
    x0: float = 1.05       # X(0) [m]
    y0: float = 0.95       # Y(0) [m]
    theta0: float = math.pi / 6  # theta(0) [rad]
    vx0: float = 0.1       # X_dot(0) [m/s]
    vy0: float = 0.06      # Y_dot(0) [m/s]
    omega0: float = -0.02  # theta_dot(0) [rad/s]


PARAM_NAMES = Params._fields

#: Every field's unit and a one-line description (what ``ukjax params`` prints; kept next to the
#: NamedTuple above, and tested to name every field).
PARAM_INFO = {
    "m": ("kg", "nominal mass m_bar (what the controller knows); the true mass is m + dm sin(t)"),
    "dm": ("kg", "amplitude of the true mass variation m_tilde (Sec. IV)"),
    "I": ("kg m^2", "moment of inertia about the centre"),
    "L": ("m", "wheel-to-centre distance"),
    "T1": ("N/V", "motor force per volt (eq. 4; not given by the paper)"),
    "T2": ("N s/m", "motor damping (eq. 4; not given by the paper)"),
    "dT1": ("-", "relative error of the true T1: T1_true = T1 (1 + dT1)"),
    "dT2": ("-", "relative error of the true T2: T2_true = T2 (1 + dT2)"),
    "fx": ("N", "constant external force on X"),
    "fy": ("N", "constant external force on Y"),
    "ftheta": ("N m", "constant external torque on theta"),
    "Omega": ("-", "Omega = Omega * I (eq. 20), positive"),
    "k_c": ("1/s", "feedback gain of tau2 (eq. 22)"),
    "eps": ("-", "boundary layer of tau3 (eq. 28)"),
    "k_a": ("-", "adaptation gain of the leakage law (eq. 29)"),
    "k_b": ("1/s", "leakage of the adaptive law (eq. 29)"),
    "lam": ("1/s", "servo-constraint stabilisation c = xd_dot - lam (x - x_d); 0: the paper's literal constraint"),
    "alpha0": ("-", "initial adaptive parameter alpha_tilde(0)"),
    "Kp": ("1/s^2", "PID proportional gain, tau = M_bar (Kp e + Ki int e + Kd e_dot)"),
    "Ki": ("1/s^3", "PID integral gain"),
    "Kd": ("1/s", "PID derivative gain"),
    "U_max": ("V", "per-wheel voltage limit; inf (JSON null): no limit"),
    "noise_q": ("m, rad", "std of the measured X, Y and theta noise (sampled control only)"),
    "noise_v": ("m/s, rad/s", "std of the measured velocity noise (sampled control only)"),
    "noise_seed": ("-", "integer seed of the measurement noise"),
    "t_s": ("s", "settling time after which e_max, e_ss_rms and U_peak_ss are taken"),
    "settle_band": ("m", "||e|| band of the settling time t_settle and the overshoot"),
    "x0": ("m", "initial X"),
    "y0": ("m", "initial Y"),
    "theta0": ("rad", "initial heading theta"),
    "vx0": ("m/s", "initial X velocity"),
    "vy0": ("m/s", "initial Y velocity"),
    "omega0": ("rad/s", "initial yaw rate"),
}

#: The paper's initial conditions per trajectory (Sec. IV and eq. 54).
INITIAL_STATE = {
    "circle": dict(x0=1.05, y0=0.95, theta0=math.pi / 6, vx0=0.1, vy0=0.06, omega0=-0.02),
    "square": dict(x0=1.1, y0=0.1, theta0=math.pi / 6, vx0=0.1, vy0=0.1, omega0=-0.02),
    # the nonholonomic example starts on its constraint (see trajectory.py)
    "unicycle": dict(x0=1.0, y0=0.5, theta0=0.0, vx0=0.5, vy0=0.0, omega0=1.0),
}

#: Default RK4 step per trajectory [s]. On the square the path is fast (|xd_dot| up to 1.4 m/s), so
#: alpha and Gamma = alpha (||q_dot|| + 1)^2 grow, and the boundary-layer loop gain
#: Gamma^2 / (eps Omega) reaches about 5000 1/s: at dt = 1e-3 RK4 is outside its stability region
#: (|lambda dt| < 2.8) and the voltages chatter (U_rms 3% off solve_ivp); and the path's
#: acceleration jumps at every corner, inside a step. Measured against solve_ivp over 20 s:
#: dt = 5e-4 gives e_max 7.8% high, dt = 2.5e-4 gives e_max within 1.4%, e_ss_rms within 0.1%.
DEFAULT_DT = {"circle": 1e-3, "square": 2.5e-4, "unicycle": 1e-3}

#: Parameters that must be strictly positive.
POSITIVE = ("m", "I", "L", "T1", "T2", "Omega", "k_c", "eps", "k_a", "k_b", "settle_band")
#: Parameters that must be non-negative.
NON_NEGATIVE = ("lam", "alpha0", "Kp", "Ki", "Kd", "t_s", "noise_q", "noise_v", "noise_seed")
#: Parameters that may be +inf (meaning "no limit").
MAY_BE_INF = ("U_max",)
#: Hardware parameters: read by every controller's loop, not by one controller's law.
HARDWARE = ("U_max", "noise_q", "noise_v", "noise_seed")

ARC_GAINS = ("Omega", "k_c", "eps", "k_a", "k_b", "lam", "alpha0")
PID_GAINS = ("Kp", "Ki", "Kd")
#: The parameters each controller reads (everything else is the plant, metrics or start).
CONTROLLER_PARAMS = {"arc": ARC_GAINS, "pid": PID_GAINS}
#: The default RK4 step of a trajectory without an entry in DEFAULT_DT (user paths) [s].
FALLBACK_DT = 1e-3


def default_dt(trajectory: str) -> float:
    """The default RK4 step of a trajectory [s]: the one place this default lives (DEFAULT_DT)."""
    return DEFAULT_DT.get(trajectory, FALLBACK_DT)


def unused_params(controller: str, names) -> tuple:
    """The names among ``names`` that ``controller`` never reads (the other controller's gains)."""
    ignored = {n for c, gains in CONTROLLER_PARAMS.items() if c != controller for n in gains}
    return tuple(n for n in names if n in ignored)


def initial_state_defaults(trajectory) -> dict:
    """Default x0..omega0 of a trajectory (a name or a trajectory.Constraint).

    The shipped trajectories start where the paper starts them (INITIAL_STATE: the circle and
    the square with their initial offset). A user-registered path starts on the path at t = 0,
    with the path's velocity, heading 0 and no yaw rate; a constraint without a path starts at
    the circle's start.
    """
    from . import trajectory as traj  # the registry (imports jax; params itself does not need it)
    con = traj.get(trajectory)
    if traj.BUILTIN.get(con.name) is con:
        return dict(INITIAL_STATE[con.name])
    if con.path is None:
        return dict(INITIAL_STATE["circle"])
    x_d, xd_dot, _ = traj.path_and_derivatives(con.path, 0.0)
    return dict(x0=float(x_d[0]), y0=float(x_d[1]), theta0=0.0,
                vx0=float(xd_dot[0]), vy0=float(xd_dot[1]), omega0=0.0)


def default_params(trajectory="circle", **overrides) -> Params:
    """The project defaults (docs/model.md), with the default initial state of ``trajectory``.

    Args:
      trajectory: a trajectory name or Constraint (see ``initial_state_defaults``).
      **overrides: any Params field.
    Raises:
      ValueError: on an unknown name or an invalid value (see ``validate``).
    """
    base = dict(Params()._asdict())
    base.update(initial_state_defaults(trajectory))
    unknown = sorted(set(overrides) - set(PARAM_NAMES))
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r}; known: {', '.join(PARAM_NAMES)}")
    base.update({k: float(v) for k, v in overrides.items()})
    p = Params(**base)
    validate(p)
    return p


def validate(p: Params) -> None:
    """Raise ValueError naming the first invalid field of a Params of Python floats."""
    for name, v in p._asdict().items():
        v = float(v)
        if not (math.isfinite(v) or (name in MAY_BE_INF and v == math.inf)):
            raise ValueError(f"parameter {name} must be finite, got {v}")
    for name in POSITIVE:
        if not getattr(p, name) > 0:
            raise ValueError(f"parameter {name} must be > 0, got {getattr(p, name)}")
    for name in NON_NEGATIVE:
        if getattr(p, name) < 0:
            raise ValueError(f"parameter {name} must be >= 0, got {getattr(p, name)}")
    if not p.U_max > 0:
        raise ValueError(f"parameter U_max must be > 0 (inf: no limit), got {p.U_max}")
    if float(p.noise_seed) != int(p.noise_seed) or p.noise_seed >= 2 ** 32:
        raise ValueError(f"parameter noise_seed must be an integer in [0, 2^32), got {p.noise_seed}")
    if not abs(p.dm) < p.m:
        raise ValueError(f"|dm| must be < m so the true mass stays positive, got dm={p.dm}, m={p.m}")
    if not (p.dT1 > -1 and p.dT2 > -1):
        raise ValueError("dT1 and dT2 must be > -1 (true T1, T2 positive)")


def _number(v, what: str) -> float:
    """A JSON/TOML number as a finite float, or ValueError naming ``what``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{what} must be a number, got {type(v).__name__}")
    try:
        x = float(v)
    except OverflowError:
        raise ValueError(f"{what} is too large for a float") from None
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {x}")
    return x


#: the top-level keys of a gains file in its {"params": ...} form (tune's gains.json writes them all)
GAINS_FILE_KEYS = ("controller", "trajectory", "params", "tuned", "T", "dt", "hardware")


def gains_from_mapping(data, source: str = "gains") -> tuple:
    """Parameter overrides from a parsed gains file.

    Accepts {name: value} or {"controller": ..., "trajectory": ..., "params": {name: value}}.

    Args:
      data: the parsed JSON value.
      source: what to call it in messages (the file name).
    Returns:
      (controller or None, {name: float}).
    Raises:
      ValueError naming the source and the offending key.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{source} must hold a JSON object, got {type(data).__name__}")
    controller = data.get("controller")
    if controller is not None and controller not in CONTROLLER_PARAMS:
        raise ValueError(f"{source}: unknown controller {controller!r}; known: {', '.join(CONTROLLER_PARAMS)}")
    if "params" in data:
        unknown = sorted(set(data) - set(GAINS_FILE_KEYS))
        if unknown:
            raise ValueError(f"{source}: unknown top-level key {unknown[0]!r}; known: {', '.join(GAINS_FILE_KEYS)}")
        values = data["params"]
        if not isinstance(values, dict):
            raise ValueError(f"{source}: 'params' must be an object of name: value, got {type(values).__name__}")
    else:
        values = {k: v for k, v in data.items() if k not in ("controller", "trajectory", "hardware")}
    out = {}
    for k, v in values.items():
        if k not in PARAM_NAMES:
            raise ValueError(f"{source}: unknown parameter {k!r}")
        if v is None and k in MAY_BE_INF:  # JSON has no inf: null is "no limit"
            out[k] = math.inf
            continue
        out[k] = _number(v, f"{source}: {k}")
    return controller, out
