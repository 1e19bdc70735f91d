"""The `ukjax bounds` command and the Theorem 1 section of report.md (the numbers: ukjax.bounds)."""
from __future__ import annotations

import json
import math

from .. import bounds as core
from ..params import Params
from . import common, messages

#: the one-line note when a run sets a voltage limit, sensor noise or (in its gains file) sampled
#: control: Theorem 1 covers none of them, and bounds computes the continuous, unlimited,
#: noiseless loop (so a hardware-tuned gains file is accepted, its hardware left out)
HARDWARE_NOTE = ("Theorem 1 assumes neither saturation nor sampling nor sensor noise (left out here: {what}); "
                 "these bounds (and --check) are for continuous, unlimited, noiseless control")


def hardware_note(p: Params, gains=None):
    """The note's text when U_max is finite, noise is set or the gains file's "hardware" samples,
    else None."""
    what = []
    if math.isfinite(float(p.U_max)):
        what.append(f"U_max = {float(p.U_max):g} V")
    if gains:
        hw = common.resolve_hardware(gains)
        if hw["control_period"]:
            what.append(f"the gains file's control_period = {hw['control_period']:g} s"
                        + (f" and delay {hw['delay']}" if hw["delay"] else ""))
        if hw["anti_windup"] != "none":
            what.append(f"anti-windup {hw['anti_windup']}")
    noise = [f"{k} = {float(getattr(p, k)):g}" for k in ("noise_q", "noise_v") if float(getattr(p, k)) > 0]
    what += noise
    return HARDWARE_NOTE.format(what=", ".join(what)) if what else None


def without_hardware(p: Params) -> Params:
    """p for Theorem 1's loop: no voltage limit, no sensor noise (the note says so)."""
    return p._replace(U_max=math.inf, noise_q=0.0, noise_v=0.0)


def _for_the_command_line(res: dict) -> dict:
    """Word the core's notes for the command line (the core names no flags)."""
    th = res.get("theorem_1")
    if th and th.get("T_note"):
        th["T_note"] = th["T_note"] + "; pass --d-bar"
    return res


def run(trajectory="circle", gains=None, set=None, T=20.0, dt=None, x32=False, d_bar=None,
        check=False, as_json=False):
    """``ukjax bounds``: print the Theorem 1 certificate as JSON on stdout.

    Args (the parsed flags): trajectory; gains (gains file path or None); set (list of
      "NAME=VALUE"); T, dt [s] (dt None: the trajectory's default); x32 (JAX is configured by
      cli.py before this runs); d_bar (eq. 49, None: 2 R); check (compare with the rollout).
    Raises: ValueError with a one-line message for bad input.
    """
    warnings = []  # printed once every check has passed
    _, p = common.resolve_run("bounds", trajectory, "arc", gains, set, warnings=warnings)
    from ..sim import Config
    from . import budget
    cfg = Config(trajectory=trajectory, controller="arc", T=T, dt=dt)  # bad T, dt: one line
    budget.check(f"bounds (T = {T:g} s: {cfg.n_steps:.3g} steps, each recorded)",
                 memory=budget.bounds_bytes(cfg.n_steps), hint="shorten --T or raise --dt")
    budget.check_steps(cfg.n_steps, "bounds")
    note = hardware_note(p, gains)
    res = core.compute_bounds(without_hardware(p), trajectory, T=T, dt=dt, d_bar=d_bar, check=check)
    for msg in warnings + ([note] if note else []):
        messages.warn("bounds", msg)
    if as_json:
        print(json.dumps(_for_the_command_line(res), indent=2, allow_nan=True))
    else:  # the table for people (app/bounds_table.py)
        from .bounds_table import bounds_table
        print(bounds_table(_for_the_command_line(res)))
    return 0


def report_markdown(p: Params, trajectory="circle", T: float = 20.0, dt: float | None = None) -> str:
    """A Markdown section "Theorem 1, computed" for report.md (runs compute_bounds with check)."""
    b = core.compute_bounds(p, trajectory, T=T, dt=dt, check=True)
    a3 = b["assumption_3"]
    lines = ["## Theorem 1, computed (`ukjax bounds --check`)", ""]
    if b["theorem_1"] is None:
        return "\n".join(lines + [f"rho_c = {a3['rho_c']:.6g}: Assumption 3 fails, no bound.", ""])
    th, a4, ck = b["theorem_1"], b["assumption_4"], b["check"]

    def f(v):
        return "n/a" if v is None else f"{v:.4g}"

    lines += [
        f"Trajectory {b['trajectory']}, T = {b['T']:.4g} s, the adaptive robust control's gains.",
        "",
        "| quantity | value |", "| --- | --- |",
        f"| rho_c (eq. 21), Assumption 3 {'holds' if a3['holds'] else 'fails'} | {f(a3['rho_c'])} |",
        f"| alpha (Assumption 4, empirical: max along the rollout) | {f(a4['alpha'])} |",
        f"| kappa_1, kappa_2, kappa_3 (eq. 47) | {f(th['kappa_1'])}, {f(th['kappa_2'])}, {f(th['kappa_3'])} |",
        f"| xi_1, xi_2 | {f(th['xi_1'])}, {f(th['xi_2'])} |",
        f"| R (eq. 48) | {f(th['R'])} |",
        f"| r = norm of psi(0) | {f(th['r'])} |",
        f"| d(r) (eq. 48) vs measured max norm of psi | {f(th['d_r'])} vs {f(ck['max_psi'])} |",
        f"| underline d, d_bar | {f(th['d_underline'])}, {f(th['d_bar'])} |",
        f"| T(d_bar, r) (eq. 49, corrected) vs measured settling time | {f(th['T_d_bar_r'])} s vs {f(ck['t_settle'])} s |",
        f"| T as printed / Corless-Leitmann | {f(th['T_as_printed'])} s / {f(th['T_corless_leitmann'])} s |",
        f"| ultimate tracking-error bound underline-d / lam vs measured e_max (t >= t_s) | "
        f"{f(th.get('e_ultimate_bound'))} m vs {f(ck.get('e_max_after_t_s'))} m |",
        f"| Lyapunov inequality (47) along the rollout | {'holds' if ck['lyapunov_47_holds'] else 'FAILS'} |",
        "",
        f"Verdict: {ck['verdict']}.",
        "",
        "psi = (Upsilon, alpha_tilde - alpha); alpha is empirical, so these bounds certify this "
        "trajectory only. Eq. (49) as printed is corrected (docs: Theorem 1, measured).",
        "",
    ]
    return "\n".join(lines)
