"""Parameter types and their data (no functions of the run): the omni robot's Params, the shared
groups by owner, units, defaults, and make_params for another system's type.

params.py re-exports all of it and adds the resolution and validation (default_params, gains
files).

Defaults follow the project's reading of the paper (docs: the model and its reading notes: the
gaps the paper leaves filled and documented). The names are the ones accepted by ``ukjax
simulate --set NAME=VALUE``, gains files and sweep specs.

``Params`` is the omni robot's (the paper's system). Every system's parameter type holds the same
groups by owner: its plant, the controllers' gains (ARC_GAINS, PID_GAINS), the hardware
(HARDWARE), the metrics (METRIC_PARAMS) and its start; ``make_params`` builds another system's
type from its plant and start fields and the shared groups (ukjax/system.py, ukjax/systems/).
A flat name addresses one field, so --set names, gains files and sweep specs stay flat.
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
    k_e: float = 0.0       # state-dependent leakage of the 'state-leakage' law: (k_b + k_e exp(-||Upsilon||)) [1/s]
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
    "k_e": ("1/s", "state-dependent leakage of the 'state-leakage' law: alpha_dot = ... - (k_b + k_e exp(-||Upsilon||)) alpha"),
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
NON_NEGATIVE = ("k_e", "lam", "alpha0", "Kp", "Ki", "Kd", "t_s", "noise_q", "noise_v", "noise_seed")
#: Parameters that may be +inf (meaning "no limit").
MAY_BE_INF = ("U_max",)
#: Hardware parameters: read by every controller's loop, not by one controller's law.
HARDWARE = ("U_max", "noise_q", "noise_v", "noise_seed")

#: ARC's gains (the paper's law); LAW_GAINS: those of the other adaptive laws (control.LAWS)
ARC_GAINS = ("Omega", "k_c", "eps", "k_a", "k_b", "lam", "alpha0")
LAW_GAINS = ("k_e",)
PID_GAINS = ("Kp", "Ki", "Kd")
#: The metrics' own parameters.
METRIC_PARAMS = ("t_s", "settle_band")
#: The fields every system's parameter type shares, by owner, in this order (between its plant
#: and its start): the controllers' gains, the hardware and the metrics.
SHARED = ARC_GAINS[:5] + LAW_GAINS + ARC_GAINS[5:] + PID_GAINS + HARDWARE + METRIC_PARAMS
#: The omni robot's own fields: its plant (before SHARED) and its start (after).
OMNI_PLANT = ("m", "dm", "I", "L", "T1", "T2", "dT1", "dT2", "fx", "fy", "ftheta")
OMNI_START = ("x0", "y0", "theta0", "vx0", "vy0", "omega0")
#: The parameters each controller reads (everything else is the plant, metrics or start); the
#: controller registry (control.CONTROLLERS) is the one source, this view is kept for callers.
CONTROLLER_PARAMS = {"arc": ARC_GAINS, "pid": PID_GAINS}
#: The default RK4 step of a trajectory without an entry in DEFAULT_DT (user paths) [s].
FALLBACK_DT = 1e-3


def make_params(name: str, plant: dict, start: dict) -> type:
    """A system's parameter type: a flat NamedTuple of its plant fields, the shared groups (SHARED,
    with the omni robot's defaults) and its start fields.

    Args:
      name: the class name.
      plant, start: {field: default}, in order.
    """
    shared = {f: Params._field_defaults[f] for f in SHARED}
    fields = {**plant, **shared, **start}
    if len(fields) != len(plant) + len(shared) + len(start):
        raise ValueError(f"{name}: a plant or start field repeats a shared field's name")
    cls = NamedTuple(name, [(f, float) for f in fields])
    cls.__new__.__defaults__ = tuple(fields.values())
    return cls


