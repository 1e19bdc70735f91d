"""The scalar objective used by ``ukjax tune`` and reported by ``ukjax simulate`` as ``objective``.

J = w_e e_rms / E_REF + w_ss e_ss_rms / ESS_REF + w_u U_rms / U_REF + w_alpha alpha_max
    + w_peak U_peak / U_PEAK_REF + w_sat U_excess2 / U_REF^2
with U_rms = sqrt(mean_i U_i_rms^2) over the three wheels and U_peak the largest |U_i| of the run
(w_peak = 0 by default; set it to penalise start-up voltage spikes), and U_excess2 the mean of
sum_i relu(|U_cmd,i| - U_max)^2, the command beyond a voltage limit (0 without a limit, so J is
unchanged there; with a limit it gives tuning a useful gradient where sat_frac has none). The default rewards what
Table 2 rewards: small tracking error over the whole run (transient included), small
steady-state error, and low RMS wheel voltage. The references make each term about 1-10 for the
paper's gains.
"""
from __future__ import annotations

from typing import NamedTuple

from .numerics import safe_sqrt

E_REF = 1e-3     # [m]
ESS_REF = 1e-4   # [m]
U_REF = 10.0     # [V]
U_PEAK_REF = 100.0  # [V]


class Weights(NamedTuple):
    w_e: float = 1.0      # weight of e_rms / 1 mm
    w_ss: float = 1.0     # weight of e_ss_rms / 0.1 mm
    w_u: float = 1.0      # weight of U_rms / 10 V
    w_alpha: float = 0.0  # weight of alpha_max
    w_peak: float = 0.0   # weight of U_peak / 100 V
    w_sat: float = 1.0    # weight of U_excess2 / (10 V)^2 (the command beyond U_max)


def objective(metrics, w: Weights = Weights()):
    """The objective J of a metrics mapping (works on arrays: batched metrics give batched J)."""
    u_rms = safe_sqrt((metrics["U_A_rms"] ** 2 + metrics["U_B_rms"] ** 2 + metrics["U_C_rms"] ** 2) / 3.0)
    return (w.w_e * metrics["e_rms"] / E_REF + w.w_ss * metrics["e_ss_rms"] / ESS_REF
            + w.w_u * u_rms / U_REF + w.w_alpha * metrics["alpha_max"]
            + w.w_peak * metrics.get("U_peak", 0.0) / U_PEAK_REF
            + w.w_sat * metrics.get("U_excess2", 0.0) / U_REF ** 2)


def describe(w: Weights = Weights()) -> dict:
    """The formula and weights, for summary files."""
    return {"formula": "w_e*e_rms/E_REF + w_ss*e_ss_rms/ESS_REF + w_u*U_rms/U_REF + w_alpha*alpha_max"
                       " + w_peak*U_peak/U_PEAK_REF + w_sat*U_excess2/U_REF^2, U_rms = sqrt(mean(U_A_rms^2, U_B_rms^2, U_C_rms^2))",
            "E_REF": E_REF, "ESS_REF": ESS_REF, "U_REF": U_REF, "U_PEAK_REF": U_PEAK_REF, **w._asdict()}
