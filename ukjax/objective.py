"""The scalar objective used by ``ukjax tune`` and reported by ``ukjax simulate`` as ``objective``.

J = w_e e_rms / E_REF + w_ss e_ss_rms / ESS_REF + w_u U_rms / U_REF + w_alpha alpha_max
    + w_peak U_peak / U_PEAK_REF + w_sat U_excess2 / U_REF^2 + w_tv [hardware] U_tv / U_TV_REF
with U_rms = sqrt(mean_i U_i_rms^2) over the three wheels and U_peak the largest |U_i| of the run
(w_peak = 0 by default; set it to penalise start-up voltage spikes), and U_excess2 the mean of
sum_i relu(|U_cmd,i| - U_max)^2, the command beyond a voltage limit (0 without a limit, so J is
unchanged there; with a limit it gives tuning a useful gradient where sat_frac has none), and
U_tv the voltage activity after t_s (total variation per second, metrics.py), counted only when
the run has hardware (a voltage limit or sampled control: the ``hardware`` metric), so that a
continuous run without a limit keeps the J it always had, to the bit. U_TV_REF = 100 V/s is a
10 V swing every 0.1 s; a chattering run at 24 V with 1-5 ms sampling reaches 1800-9000 V/s, a
smooth one 150-800 V/s (most of it noise). The default rewards what
Table 2 rewards: small tracking error over the whole run (transient included), small
steady-state error, and low RMS wheel voltage. The references make each term about 1-10 for the
paper's gains.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .numerics import safe_sqrt

E_REF = 1e-3     # [m]
ESS_REF = 1e-4   # [m]
U_REF = 10.0     # [V]
U_PEAK_REF = 100.0  # [V]
U_TV_REF = 100.0  # [V/s]


class Weights(NamedTuple):
    w_e: float = 1.0      # weight of e_rms / 1 mm
    w_ss: float = 1.0     # weight of e_ss_rms / 0.1 mm
    w_u: float = 1.0      # weight of U_rms / 10 V
    w_alpha: float = 0.0  # weight of alpha_max
    w_peak: float = 0.0   # weight of U_peak / 100 V
    w_sat: float = 1.0    # weight of U_excess2 / (10 V)^2 (the command beyond U_max)
    w_tv: float = 1.0     # weight of U_tv / (100 V/s), on hardware only (voltage limit or sampled control)


def input_rms_names(m) -> list:
    """The per-input RMS metrics of a metrics mapping (omni: U_A_rms, U_B_rms, U_C_rms), sorted."""
    return sorted(k for k in m if k.startswith("U_") and k.endswith("_rms") and k != "U_rms")


def _u_term(m, v):
    names = input_rms_names(m)
    total = m[names[0]] ** 2
    for k in names[1:]:
        total = total + m[k] ** 2
    return v * safe_sqrt(total / float(len(names))) / U_REF


#: The terms of J: (weight's name, the metrics the term reads, term(metrics, weight)). U_peak and
#: U_excess2 default to 0 when absent. The w_u term reads every per-input RMS (the omni robot's
#: three wheels; ``needed``'s inputs).
TERMS = (
    ("w_e", ("e_rms",), lambda m, v: v * m["e_rms"] / E_REF),
    ("w_ss", ("e_ss_rms",), lambda m, v: v * m["e_ss_rms"] / ESS_REF),
    ("w_u", ("U_A_rms", "U_B_rms", "U_C_rms"), _u_term),
    ("w_alpha", ("alpha_max",), lambda m, v: v * m["alpha_max"]),
    ("w_peak", ("U_peak",), lambda m, v: v * m.get("U_peak", 0.0) / U_PEAK_REF),
    ("w_sat", ("U_excess2",), lambda m, v: v * m.get("U_excess2", 0.0) / U_REF ** 2),
    ("w_tv", ("U_tv",), lambda m, v: v * _on_hardware(m, m.get("U_tv", 0.0)) / U_TV_REF),
)


def _on_hardware(m, value):
    """value where the run has hardware (the 'hardware' metric; absent: none), else 0 (Python
    values stay Python values)."""
    hw = m.get("hardware", False)
    if isinstance(hw, (bool, np.bool_)):
        return value if hw else 0.0
    return jnp.where(hw, value, 0.0)


def _used(v) -> bool:
    """A term counts unless its weight is a number equal to 0 (a traced weight always counts)."""
    return not isinstance(v, (int, float)) or v != 0


def needed(w: Weights = Weights(), hardware: bool = True, inputs=("A", "B", "C")) -> tuple:
    """The metrics J reads with weights w (a term of weight 0 reads nothing): what a rollout whose
    only use is J must compute (sim.Config.metrics). With every weight 0, J = 0 * e_rms.
    hardware=False (a continuous run without a voltage limit): the U_tv term is 0 and reads nothing.
    inputs: the system's input names (System.inputs; the omni robot's wheels by default)."""
    per_u = tuple(f"U_{i}_rms" for i in inputs)
    terms = [(name, per_u if name == "w_u" else ms) for name, ms, _ in TERMS
             if _used(getattr(w, name)) and (hardware or name != "w_tv")]
    return tuple(sorted({m for _, ms in terms for m in ms})) or ("e_rms",)


def objective(metrics, w: Weights = Weights()):
    """The objective J of a metrics mapping (works on arrays: batched metrics give batched J).

    A term of weight 0 is left out, so ``metrics`` needs only ``needed(w)``. That changes no bit
    of J where the metrics are finite (x + 0 * m = x, but for the sign of a zero); a non-finite
    metric of weight 0 no longer makes J NaN."""
    J = None
    for name, _, term in TERMS:
        v = getattr(w, name)
        if _used(v):
            J = term(metrics, v) if J is None else J + term(metrics, v)
    return 0.0 * metrics["e_rms"] if J is None else J


def describe(w: Weights = Weights()) -> dict:
    """The formula and weights, for summary files."""
    return {"formula": "w_e*e_rms/E_REF + w_ss*e_ss_rms/ESS_REF + w_u*U_rms/U_REF + w_alpha*alpha_max"
                       " + w_peak*U_peak/U_PEAK_REF + w_sat*U_excess2/U_REF^2 + w_tv*U_tv/U_TV_REF (U_tv only on hardware:"
                       " a voltage limit or sampled control), U_rms = sqrt(mean(U_A_rms^2, U_B_rms^2, U_C_rms^2))",
            "E_REF": E_REF, "ESS_REF": ESS_REF, "U_REF": U_REF, "U_PEAK_REF": U_PEAK_REF,
            "U_TV_REF": U_TV_REF, **w._asdict()}
