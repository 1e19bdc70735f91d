"""The closed loop as named stages: sensor -> controller -> actuator -> plant (one vector field).

    meas = sensor(y)                                  ideal: the true q, q_dot
    tau, ctrl_dot = controller.apply(p, ctrl, t, meas)  e.g. ARC: tau1 (15) + tau2 (22) + tau3 (26-28), law (29)
    force = actuator(p, tau, meas)                    unlimited: T1_true J^T (T1 J^T)^-1 tau = (1 + dT1) tau
    q_ddot = plant(p, t, q_dot, force)                eqs. (5)-(7) with the true m(t), T2, f_ext

The controller is evaluated inside the ODE right-hand side (continuous-time control, as a
solve_ivp reference does). The wheel voltages U = (T1 J^T)^-1 tau are formed only at grid
points, for the metrics and records (``with_out``).
"""
from __future__ import annotations

from typing import NamedTuple

from . import control, robot
from .metrics import GridPoint


class LoopState(NamedTuple):
    """ODE state, one scalar per leaf (structure of arrays: under vmap each leaf is one (batch,)
    array, which XLA:CPU fuses and vectorises far better than (batch, 3) slices)."""
    q: tuple        # (X [m], Y [m], theta [rad])
    q_dot: tuple    # (X_dot, Y_dot, theta_dot)
    ctrl: tuple     # the controller's state pytree (ARC: alpha_tilde; PID: the error integral)


def sensor(p, y: LoopState) -> control.Measurement:
    """What the controller measures: the true state (ideal sensors)."""
    return control.Measurement(y.q, y.q_dot)


def tracking_error(con, p, t, q) -> tuple:
    """e = (X - x_d(t), Y - y_d(t)) [m]; against the start point when the constraint has no path."""
    ref = con.path(t) if con.path is not None else (p.x0, p.y0)
    return q[0] - ref[0], q[1] - ref[1]


def initial_state(ctrl: control.Controller, p) -> LoopState:
    """The start: x0..omega0 and the controller's init."""
    return LoopState((p.x0, p.y0, p.theta0), (p.vx0, p.vy0, p.omega0), ctrl.init(p))


def vector_field(con, ctrl: control.Controller, p):
    """The closed-loop field (t, y, with_out) -> (dy, GridPoint or None) for the integrator."""
    def field(t, y: LoopState, with_out: bool):
        meas = sensor(p, y)
        tau, ctrl_dot = ctrl.apply(p, y.ctrl, t, meas)
        force = robot.ideal_motor_force(p, tau)
        q_ddot = robot.plant_acceleration(p, t, y.q_dot, force)
        dy = LoopState(y.q_dot, q_ddot, ctrl_dot)
        if not with_out:
            return dy, None
        U = robot.voltages(tau, meas.q[2], p.L, p.T1)
        return dy, GridPoint(tracking_error(con, p, t, y.q), U, ctrl.adaptive(p, y.ctrl))
    return field
