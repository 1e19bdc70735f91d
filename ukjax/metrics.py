"""The Table-2 metrics as an observer of the rollout (init / update / finalize).

Trapezoidal rule on the step grid with t = 0 included (docs/model.md):
  e_x_rms = sqrt(int e_x^2 dt / T), likewise e_y_rms; e_rms = sqrt(e_x_rms^2 + e_y_rms^2);
  U_i_rms = sqrt(int U_i^2 dt / T); e_max = max ||e|| and
  e_ss_rms = sqrt(int_{t_s}^T ||e||^2 dt / (T - t_s)) over t >= t_s; U_peak = max |U_i| over the
  grid and the wheels (RMS hides start-up spikes); alpha_max = max alpha_tilde.
With an actuator limit (issue 10) the voltage metrics are those of the applied voltages, and
U_cmd_peak (largest commanded |U|), sat_frac (fraction of grid points, or of control periods
when sampled, with a saturated wheel), U_excess2 (mean of sum_i relu(|U_cmd,i| - U_max)^2, the
tuning penalty) say what the limit did; U_peak_ss is the applied peak over t >= t_s.
U_rms = sqrt(mean_i U_i_rms^2) (the wheels together). U_tv is the total variation of the applied
voltages after t_s per second, mean over the wheels: sum |U_i(k) - U_i(k-1)| over consecutive
observations at or after t_s (every held sample in sampled mode, every grid point in continuous
mode), divided by 3 (T - t_s) [V/s]. chattering (CHATTER_FRACTION) and lost (LOST_FRACTION) are
flags read from these; hardware says whether the run has a voltage limit or sampled control
(the objective's voltage-activity term counts only then). t_settle is the first grid time after which ||e|| stays within
settle_band until T (0 if it never leaves the band; T, with settled = false, if it is outside at
T); overshoot is the largest ||e|| after the error first enters the band. In sampled mode the voltage metrics are exact for the holds:
U_i_rms = sqrt(sum_k U_i,k^2 Tc / T), no command at t = T.
The objective J is computed from these outside the rollout (objective.py).
"""
from __future__ import annotations

import functools
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from . import actuator
from .integrate import Observer
from .numerics import safe_div, safe_hypot, safe_sqrt

def names_for(errors=("x", "y"), inputs=("A", "B", "C")) -> tuple:
    """The metric names of a system with these tracked-output and input names (System.errors,
    System.inputs): e_<error>_rms and U_<input>_rms per component, the rest shared."""
    return (tuple(f"e_{e}_rms" for e in errors) + ("e_rms", "e_ss_rms", "e_max")
            + tuple(f"U_{i}_rms" for i in inputs)
            + ("U_rms", "U_tv", "U_peak", "alpha_max", "U_peak_ss", "U_cmd_peak", "sat_frac", "U_excess2",
               "t_settle", "overshoot", "settled", "chattering", "lost", "hardware", "diverged"))


def metric_names(system=None) -> tuple:
    """The metric names of a system (a System or name; None: the omni robot, METRIC_NAMES)."""
    if system is None:
        return METRIC_NAMES
    from . import system as S
    sys_ = S.get(system)
    return names_for(sys_.errors, sys_.inputs)


#: The omni robot's metrics (the paper's Table 2 and the hardware metrics).
METRIC_NAMES = names_for()
#: Boolean metrics (the rest are floats).
FLAG_METRICS = ("settled", "chattering", "lost", "hardware", "diverged")
#: Metrics every rollout returns, whatever it was asked for (from the result code and the config).
ALWAYS = ("hardware", "diverged")

#: A run ``chatters`` when, after t_s, its applied wheel voltages move on average by more than
#: this fraction of their peak (at least CHATTER_FLOOR_V) at every control update:
#: U_tv * Tc > CHATTER_FRACTION * max(U_peak_ss, CHATTER_FLOOR_V), with Tc = dt for continuous
#: control. Such a voltage reverses across a good part of its range every few updates; its
#: metrics then depend on rounding (a single run and the same run in a batch differ).
CHATTER_FRACTION = 0.1
CHATTER_FLOOR_V = 1.0
#: A run is ``lost`` when its largest tracking error after t_s exceeds this fraction of the
#: path's size (half the longest side of the desired path's bounding box over [0, max(T, 20 s)],
#: at least LOST_MIN_SIZE; sim.path_size): it left the path rather than tracked it badly (the
#: circle's threshold is 0.1 m, the square's 0.2 m). Diverged runs are lost too.
LOST_FRACTION = 0.2
LOST_MIN_SIZE = 0.05  # [m]


class GridPoint(NamedTuple):
    """What the metrics see at a grid point: the tracking error, the inputs, alpha_tilde."""
    e: tuple        # the tracking error's components (omni: e_x, e_y [m])
    U: Optional[tuple]      # applied inputs (omni: U_A, U_B, U_C [V]); None in sampled mode (the holds count)
    alpha: tuple    # alpha_tilde components [-]
    U_cmd: Optional[tuple] = None  # commanded voltages, when the actuator has a limit


class Acc(NamedTuple):
    """Metric accumulators (trapezoidal sums and running maxima); None for one the run does not
    keep (``table2``'s needs)."""
    e2: tuple           # integrals of each error component squared (omni: e_x^2, e_y^2)
    u2: tuple           # integrals of each applied input squared (omni: U_A^2, U_B^2, U_C^2)
    ess2: jax.Array     # integral of ||e||^2 over t >= t_s
    e_max: jax.Array    # max ||e|| over t >= t_s
    alpha_max: jax.Array
    u_peak: jax.Array   # max |U_i| (applied)
    u_peak_ss: jax.Array  # the same over t >= t_s
    t_out: jax.Array = None     # last grid time with ||e|| > settle_band (-1: never)
    entered: jax.Array = None   # ||e|| has been <= settle_band at some grid point
    overshoot: jax.Array = None  # max ||e|| after it first entered the band
    lim: Optional[tuple] = None  # with a limit: (max |U_cmd|, count saturated, integral of excess^2)
    tv: Optional[tuple] = None   # (sum of |U_i(k) - U_i(k-1)| after t_s over the wheels, last U, last in t >= t_s)


#: The metrics each accumulator serves (``table2`` keeps an accumulator only for a metric it needs).
#: Without a limit U_cmd_peak is U_peak (u_peak) and the limit metrics are constants.
def serves(names=None) -> dict:
    """SERVES for a system's metric names (its e_<error>_rms and U_<input>_rms)."""
    names = METRIC_NAMES if names is None else names
    per_e = tuple(n for n in names if n.startswith("e_") and n.endswith("_rms") and n not in ("e_rms", "e_ss_rms"))
    per_u = tuple(n for n in names if n.startswith("U_") and n.endswith("_rms") and n != "U_rms")
    return dict(SERVES, e2=per_e + ("e_rms",), u2=per_u)


SERVES = {
    "e2": ("e_x_rms", "e_y_rms", "e_rms"), "u2": ("U_A_rms", "U_B_rms", "U_C_rms"),
    "ess2": ("e_ss_rms",), "e_max": ("e_max",), "alpha_max": ("alpha_max",),
    "u2_all": ("U_rms",),
    "u_peak": ("U_peak", "U_cmd_peak"), "u_peak_ss": ("U_peak_ss", "chattering"), "t_out": ("t_settle", "settled"),
    "entered": ("overshoot",), "overshoot": ("overshoot",),
    "lim": ("U_cmd_peak", "sat_frac", "U_excess2"), "tv": ("U_tv", "chattering"), "e_max_lost": ("lost",),
}
#: Pseudo-accumulators: metrics read from another accumulator.
_ALIASES = {"u2_all": "u2", "e_max_lost": "e_max"}


def check_needs(needs, names=None) -> tuple:
    """``needs`` as a sorted tuple of metric names; ValueError for a name that is not a metric.
    'diverged' (the rollout's result code) and 'hardware' (the config) are always there, so they
    are not listed. names: the system's metric names (default: the omni robot's)."""
    names = METRIC_NAMES if names is None else names
    needs = tuple(sorted(set(needs)))
    bad = [n for n in needs if n not in names or n in ALWAYS]
    if bad:
        known = ", ".join(n for n in names if n not in ALWAYS)
        raise ValueError(f"unknown metric {bad[0]!r}; known: {known}")
    return needs


def _replaced(acc, **thunks):
    """acc with each kept field (not None) replaced by its thunk's value; the others stay None
    and their updates are never traced."""
    return acc._replace(**{k: f() for k, f in thunks.items() if getattr(acc, k) is not None})


def settle_index(t_s, h):
    """First grid index k with k h >= t_s (a tolerance of 1e-6 steps absorbs rounding)."""
    return jnp.ceil(t_s / h - 1e-6)


def _max_abs(U):
    return functools.reduce(jnp.maximum, [jnp.abs(u) for u in U])


def table2(p, h: float, limited: bool = False, control_period: float = 0.0,
           needs: Optional[tuple] = None, path_size=LOST_MIN_SIZE, names=None) -> Observer:
    """The Table-2 observer for parameters p (t_s, alpha0, U_max) and step h [s].

    Args:
      limited: the actuator has a limit (commanded voltages are observed too).
      control_period: Tc > 0 in sampled mode: the voltage metrics are then exact for the held
        values (``sample`` is called once per hold, weight Tc); the error metrics stay on the
        dt grid.
      needs: the metrics the run must return (None: all; see check_needs). Only the
        accumulators they read are kept (SERVES): a gradient's rollout carries, updates and
        differentiates no more than its objective reads.
      path_size: the desired path's size [m] (see LOST_FRACTION).
      names: the system's metric names (metric_names; default: the omni robot's), which fix the
        numbers of error components and inputs.
    update(acc, k, t, y, g: GridPoint, last) adds grid point k; sample(acc, j, t_j, U, U_cmd)
    adds hold j; finalize(acc, n, h) -> metrics dict (METRIC_NAMES, or ``needs``, but 'diverged',
    which the rollout adds from its result code).
    """
    zero = jnp.zeros_like(p.t_s)
    sampled = control_period > 0
    names = METRIC_NAMES if names is None else names
    serving = serves(names)
    per_e = serving["e2"][:-1]
    per_u = serving["u2"]
    n_e, n_u = len(per_e), len(per_u)
    wanted = set(names) if needs is None else set(check_needs(needs, names))
    keep = {_ALIASES.get(a, a) for a, ms in serving.items() if wanted & set(ms)}
    if not limited:
        keep.discard("lim")
    h_update = control_period if sampled else h  # the time between two voltage updates

    def init():
        lim = (zero, zero, zero)
        tv = (zero, (zero,) * n_u, jnp.zeros((), bool))
        acc = Acc((zero,) * n_e, (zero,) * n_u, zero, zero, p.alpha0 + zero, zero, zero,
                  zero - 1.0, jnp.zeros((), bool), zero, lim, tv)
        return acc._replace(**{a: None for a in Acc._fields if a not in keep})

    def _voltages(acc, w, in_ss, U, U_cmd):
        peak = _max_abs(U)
        acc = _replaced(acc, u2=lambda: tuple(s + w * u * u for s, u in zip(acc.u2, U)),
                        u_peak=lambda: jnp.maximum(acc.u_peak, peak),
                        u_peak_ss=lambda: jnp.where(in_ss, jnp.maximum(acc.u_peak_ss, peak), acc.u_peak_ss),
                        tv=lambda: _variation(acc.tv, U, in_ss))
        if acc.lim is None:
            return acc
        cmd_peak, n_sat, ex2 = acc.lim
        lim = (jnp.maximum(cmd_peak, _max_abs(U_cmd)), n_sat + (_max_abs(U_cmd) > p.U_max).astype(zero.dtype),
               ex2 + w * actuator.excess2(U_cmd, p.U_max))
        return acc._replace(lim=lim)

    def update(acc: Acc, k, t, y, g: GridPoint, last):
        en = safe_hypot(*g.e)
        ks = settle_index(p.t_s, h)
        kf = k.astype(en.dtype)
        w = jnp.where((k == 0) | last, 0.5 * h, h)
        in_ss = kf >= ks
        w_ss = jnp.where(in_ss, jnp.where((kf == ks) | last, 0.5 * h, h), 0.0)
        inside = en <= p.settle_band
        acc = _replaced(
            acc,
            e2=lambda: tuple(s + w * e * e for s, e in zip(acc.e2, g.e)),
            ess2=lambda: acc.ess2 + w_ss * en * en,
            e_max=lambda: jnp.where(in_ss, jnp.maximum(acc.e_max, en), acc.e_max),
            alpha_max=lambda: jnp.maximum(acc.alpha_max, functools.reduce(jnp.maximum, g.alpha)),
            t_out=lambda: jnp.where(en > p.settle_band, t, acc.t_out),
            overshoot=lambda: jnp.where(acc.entered | inside, jnp.maximum(acc.overshoot, en), acc.overshoot),
            entered=lambda: acc.entered | inside,
        )
        if g.U is not None:
            acc = _voltages(acc, w, in_ss, g.U, g.U_cmd if limited else None)
        return acc

    def sample(acc: Acc, j, t_j, U, U_cmd):
        in_ss = t_j >= p.t_s - 1e-6 * h
        return _voltages(acc, control_period, in_ss, U, U_cmd if limited else None)

    def finalize(acc: Acc, n: int, h: float) -> dict:
        T = n * h
        t_ss = (n - settle_index(p.t_s, h)) * h

        def rms(a):
            return safe_sqrt(a / T)

        def u_tv():
            return safe_div(acc.tv[0], float(n_u) * t_ss)

        def _sum(xs):
            return functools.reduce(lambda a, b: a + b, xs)

        out = {
            **{n: (lambda i=i: rms(acc.e2[i])) for i, n in enumerate(per_e)},
            "e_rms": lambda: safe_sqrt(_sum([rms(a) ** 2 for a in acc.e2])),
            "e_ss_rms": lambda: safe_sqrt(safe_div(acc.ess2, t_ss)), "e_max": lambda: acc.e_max,
            **{n: (lambda i=i: rms(acc.u2[i])) for i, n in enumerate(per_u)},
            "U_peak": lambda: acc.u_peak,
            "U_rms": lambda: safe_sqrt(_sum(acc.u2) / (float(n_u) * T)),
            "U_tv": u_tv,
            "chattering": lambda: u_tv() * h_update > CHATTER_FRACTION * jnp.maximum(acc.u_peak_ss, CHATTER_FLOOR_V),
            "lost": lambda: acc.e_max > LOST_FRACTION * jnp.maximum(path_size, LOST_MIN_SIZE),
            "alpha_max": lambda: acc.alpha_max, "U_peak_ss": lambda: acc.u_peak_ss,
            # settled: inside the band at T (the last point out is before T)
            "settled": lambda: acc.t_out < T - 0.5 * h,
            "t_settle": lambda: jnp.where(acc.t_out < 0, 0.0, jnp.minimum(acc.t_out + h, T)),
            "overshoot": lambda: acc.overshoot,
        }
        if limited:
            n_obs = round(T / control_period) if sampled else n + 1
            out.update(U_cmd_peak=lambda: acc.lim[0], sat_frac=lambda: acc.lim[1] / n_obs,
                       U_excess2=lambda: acc.lim[2] / T)
        else:
            out.update(U_cmd_peak=lambda: acc.u_peak, sat_frac=lambda: zero, U_excess2=lambda: zero)
        return {k: f() for k, f in out.items() if k in wanted}

    return Observer(init, update, finalize, sample)


def _variation(tv, U, in_ss):
    """The total-variation accumulator after one more observation U: the step from the last
    observation counts when both are at or after t_s."""
    total, last, last_ss = tv
    step = sum(jnp.abs(u - l) for u, l in zip(U, last))
    total = total + jnp.where(in_ss & last_ss, step, 0.0)
    return total, tuple(U), in_ss
