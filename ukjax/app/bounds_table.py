"""`ukjax bounds` for people: the Theorem 1 result (ukjax.bounds.compute_bounds) as a short table
with units, the paper's symbol and equation, and the verdict first. `--json` prints the dict itself.
"""
from __future__ import annotations

import math
import textwrap

#: psi = (Upsilon, alpha_tilde - alpha): Upsilon = A q_dot - c is in m/s (the servo constraint),
#: alpha is dimensionless, so ||psi|| mixes the two; the table says so once.
PSI_UNIT = "m/s*"
FOOTNOTE = ("* psi = (Upsilon [m/s], alpha_tilde - alpha [-]), so ||psi|| and the constants built on it "
            "mix m/s and the dimensionless alpha; alpha is empirical (max along this rollout), so the "
            "bounds certify this trajectory only. Eq. (49) as printed is corrected (docs: Theorem 1, measured). "
            "--json prints every number.")


def _num(v):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, str):
        return v
    v = float(v)
    if not math.isfinite(v):
        return str(v)
    return f"{v:.4g}"


def suggested_T(T_bound: float) -> int:
    """A horizon [s] that tests the ultimate bound: T(d_bar, r) plus 10%, rounded up to 10 s."""
    return int(math.ceil(1.1 * T_bound / 10.0) * 10)


def _uub_words(th: dict, ck: dict | None, T: float) -> str:
    T_bound = th.get("T_d_bar_r")
    if T_bound is None:
        return "ultimate bound: undefined (" + (th.get("T_note") or "T(d_bar, r) has no value") + ")"
    if ck is None:
        return (f"ultimate bound: not checked (add --check --T {suggested_T(T_bound)}: "
                f"T(d_bar, r) = {T_bound:.4g} s)")
    uub = ck["uub"]
    if uub.startswith("untested"):
        return (f"ultimate bound: untested, T(d_bar, r) = {T_bound:.4g} s is beyond --T {T:g}; "
                f"rerun with --T {suggested_T(T_bound)} to test it")
    return f"ultimate bound: {uub}"


def verdict(res: dict) -> str:
    """The verdict in one line per finding (Assumption 3, uniform bound, ultimate bound, (47))."""
    a3 = res["assumption_3"]
    th, ck = res.get("theorem_1"), res.get("check")
    if th is None:
        return f"verdict: Assumption 3 fails (rho_c = {a3['rho_c']:.4g} <= -1): Theorem 1 gives no bound"
    lines = [f"Assumption 3 holds (rho_c = {a3['rho_c']:.4g} > -1)"]
    if ck is None:
        lines.append("bounds computed, not measured: add --check to compare them with a rollout")
        lines.append(_uub_words(th, None, res["T"]))
    elif ck.get("diverged"):
        lines.append("the rollout diverged: the check says nothing")
    else:
        if ck["ub_holds"]:
            lines.append(f"uniform bound holds: max ||psi|| = {ck['max_psi']:.3g} <= d(r) = {ck['d_r']:.3g} "
                         f"({ck['looseness']['d_r_over_max_psi']:.3g}x the measured peak)")
        else:
            lines.append(f"uniform bound VIOLATED: max ||psi|| = {ck['max_psi']:.3g} > d(r) = {ck['d_r']:.3g}")
        lines.append(_uub_words(th, ck, res["T"]))
        lines.append("Lyapunov inequality (47) " + ("holds at every recorded state" if ck["lyapunov_47_holds"]
                                                  else "FAILS at some recorded state"))
        e_ratio = ck.get("looseness", {}).get("e_bound_over_e_max")
        if e_ratio:
            lines.append(f"tracking-error bound underline-d / lam is {e_ratio:.3g}x the measured e_max")
    return "verdict: " + lines[0] + "\n" + "\n".join("         " + s for s in lines[1:])


def rows(res: dict) -> list:
    """Table rows: (quantity, symbol (eq.), value, unit, measured or '')."""
    a3, a4 = res["assumption_3"], res.get("assumption_4") or {}
    th, ck = res.get("theorem_1"), res.get("check") or {}
    out = [("uncertainty bound (Assumption 3)", "rho_c (21)", _num(a3["rho_c"]), "-",
            "holds" if a3["holds"] else "fails")]
    if th is None:
        return out
    out += [
        ("adaptive bound (Assumption 4, empirical)", "alpha (23)-(24)", _num(a4.get("alpha")), "-", ""),
        ("Lyapunov constants", "kappa_1, kappa_2, kappa_3 (47)",
         ", ".join(_num(th[k]) for k in ("kappa_1", "kappa_2", "kappa_3")), "-", ""),
        ("Lyapunov function bounds", "xi_1, xi_2 (48)", f"{_num(th['xi_1'])}, {_num(th['xi_2'])}", "-", ""),
        ("radius", "R (48)", _num(th["R"]), PSI_UNIT, ""),
        ("initial state", "r = ||psi(0)||", _num(th["r"]), PSI_UNIT, ""),
        ("uniform bound", "d(r) (48)", _num(th["d_r"]), PSI_UNIT,
         f"max ||psi|| = {_num(ck['max_psi'])}" if ck else ""),
        ("ultimate bound", "underline-d (48)", _num(th["d_underline"]), PSI_UNIT,
         f"final ||psi|| = {_num(ck['final_psi'])}" if ck else ""),
        ("target bound", "d_bar (49)" + (" = 2 R" if th.get("d_bar_default") else ""), _num(th["d_bar"]), PSI_UNIT, ""),
        ("time to reach d_bar", "T(d_bar, r) (49, corrected)", _num(th.get("T_d_bar_r")), "s",
         (f"settles at {_num(ck['t_settle'])} s" if ck.get("t_settle") is not None else "not settled in the run")
         if ck else ""),
        ("  as printed / Corless-Leitmann", "T (49)", f"{_num(th.get('T_as_printed'))} / "
         f"{_num(th.get('T_corless_leitmann'))}", "s", ""),
    ]
    if "e_ultimate_bound" in th:
        out.append(("tracking-error bound", "underline-d / lam", _num(th["e_ultimate_bound"]), "m",
                    f"e_max (t >= t_s) = {_num(ck.get('e_max_after_t_s'))}" if ck else ""))
    if ck:
        out.append(("largest excess of V_dot over (47)", "max(V_dot - rhs 47)", _num(ck["lyapunov_47_max_excess"]),
                    "-", "holds" if ck["lyapunov_47_holds"] else "FAILS"))
    return out


def bounds_table(res: dict) -> str:
    """The verdict, a header line and the table (plain text, fixed-width columns)."""
    head = ("quantity", "symbol (eq.)", "value", "unit", "measured (--check)" if res.get("check") else "status")
    body = rows(res)
    table = [head] + body
    widths = [max(len(r[i]) for r in table) for i in range(5)]

    def line(r):
        return "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip()
    p = res.get("params", {})
    gains = ", ".join(f"{k} = {p[k]:g}" for k in ("k_c", "eps", "k_a", "k_b", "Omega", "lam") if k in p)
    out = [verdict(res), "",
           f"Theorem 1 on the {res['trajectory']}, T = {res['T']:g} s, dt = {res['dt']:g} s; ARC gains {gains}", "",
           line(head), line(tuple("-" * w for w in widths))]
    out += [line(r) for r in body]
    if res.get("theorem_1") is not None:
        out += [""] + textwrap.wrap(FOOTNOTE, 100)
    return "\n".join(out)
