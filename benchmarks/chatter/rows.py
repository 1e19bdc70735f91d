"""The rows of issue 28's table: U_tv, e_ss_rms, J and the chattering flag of the paper's gains,
eps = 0.05, the PID with freeze and the shipped gains files at 24 V (circle, T = 20 s, dt = 1 ms,
noise_q = 1e-4, noise_v = 1e-3, one sample of delay). Also checks U_tv against the record by NumPy.

    python benchmarks/chatter/rows.py [--T 20] [--out rows.json]
"""
import argparse
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import ukjax  # noqa: E402
from ukjax import sim  # noqa: E402
from ukjax.params import default_params, gains_from_mapping  # noqa: E402
from importlib.resources import files  # noqa: E402


def gains_file(name):
    data = json.loads(files("ukjax.gains").joinpath(name).read_text())
    return gains_from_mapping(data)[1]


def rows(T):
    hw = dict(U_max=24.0, noise_q=1e-4, noise_v=1e-3)
    out = []
    for Tc in (0.005, 0.001):
        tag = "tc5ms" if Tc == 0.005 else "tc1ms"
        cases = [("ARC, paper's gains", "arc", "none", {}),
                 ("ARC, eps = 0.05", "arc", "none", {"eps": 0.05}),
                 ("PID + freeze, defaults", "pid", "freeze", {}),
                 (f"shipped circle_arc_24V_{tag}.json", "arc", "none", gains_file(f"circle_arc_24V_{tag}.json")),
                 (f"shipped circle_pid_24V_{tag}.json", "pid", "freeze", gains_file(f"circle_pid_24V_{tag}.json"))]
        for label, ctrl, aw, over in cases:
            p = default_params("circle", **{**hw, **over})
            cfg = sim.Config(controller=ctrl, T=T, dt=1e-3, control_period=Tc, delay=1, anti_windup=aw)
            t0 = time.perf_counter()
            res = sim.simulate(cfg, p, record_every=1)
            m, rec = res.metrics, res.record
            # U_tv from the record by NumPy: the held voltages at the samples t_j >= t_s
            t, U = rec["t"], rec["U"]
            held = U[:-1][t[:-1] >= p.t_s - 1e-9]  # the last row is the command at T (no hold follows)
            tv_np = np.abs(np.diff(held, axis=0)).sum() / 3 / (T - p.t_s)
            out.append(dict(run=label, Tc=Tc, U_tv=m["U_tv"], U_tv_numpy=tv_np, e_ss_rms=m["e_ss_rms"],
                            J=m["objective"], chattering=m["chattering"], lost=m["lost"], sat_frac=m["sat_frac"],
                            U_peak_ss=m["U_peak_ss"], wall_s=time.perf_counter() - t0,
                            change_per_update_over_peak=m["U_tv"] * Tc / max(m["U_peak_ss"], 1.0)))
            r = out[-1]
            print(f"| {label} | {Tc*1e3:g} ms | {r['U_tv']:.0f} ({r['U_tv_numpy']:.0f}) | {r['e_ss_rms']*1e3:.3f} mm "
                  f"| {r['J']:.2f} | {r['chattering']} | {r['lost']} | {r['sat_frac']:.2f} | {r['change_per_update_over_peak']:.3f} |", flush=True)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    print("| run | Tc | U_tv [V/s] (NumPy) | e_ss_rms | J | chattering | lost | sat_frac | U_tv Tc / U_peak_ss |\n|---|---|---|---|---|---|---|---|---|")
    r = rows(a.T)
    if a.out:
        json.dump({"cpu": open("/proc/cpuinfo").read().split("model name")[1].split("\n")[0].strip(": "),
                   "rows": r}, open(a.out, "w"), indent=1)
