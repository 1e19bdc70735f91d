"""How the PID baseline's default gains were chosen (a documented, re-runnable procedure).

The paper gives no PID gains. A baseline picked to lose proves nothing, so the defaults are the
best PID on the circle under the same objective J as the adaptive robust control
(objective.py), among gains whose RMS wheel voltages do not exceed the paper's PID column of
Table 2 (15.35, 14.35, 17.04 V). Search: a log grid over (Kp, Ki, Kd), then a finer grid
around the best point. ``python -m ukjax.app.pid_tuning`` re-runs it and prints the gains.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import xla
from .objective import objective
from .params import Params, default_params
from .sim import Config, rollout

PAPER_PID_U = (15.3474, 14.3483, 17.0365)


def _with_objective(m):
    return dict(m, objective=objective(m))


def evaluate_pid_grid(Kp, Ki, Kd, T=20.0, dt=1e-3, trajectory="circle", chunk=512):
    """Metrics (dict of NumPy arrays) of PID rollouts for the flattened gain arrays Kp, Ki, Kd."""
    cfg = Config(trajectory=trajectory, controller="pid", T=T, dt=dt)
    base = default_params(trajectory)
    axes = Params(*[0 if f in ("Kp", "Ki", "Kd") else None for f in Params._fields])
    run = xla.jit(jax.vmap(lambda p: _with_objective(rollout(cfg, p)[0]), in_axes=(axes,)))
    n = len(Kp)
    out = []
    for s in range(0, n, chunk):
        sl = slice(s, min(n, s + chunk))
        pad = chunk - (sl.stop - sl.start)
        g = [np.pad(np.asarray(a, float)[sl], (0, pad), mode="edge") for a in (Kp, Ki, Kd)]
        p = base._replace(Kp=jnp.asarray(g[0]), Ki=jnp.asarray(g[1]), Kd=jnp.asarray(g[2]))
        m = jax.device_get(run(p))
        out.append({k: np.asarray(v)[: chunk - pad] for k, v in m.items()})
    return {k: np.concatenate([o[k] for o in out]) for k in out[0]}


def _best(Kp, Ki, Kd, m):
    ok = (~m["diverged"]) & np.all([m[f"U_{w}_rms"] <= u for w, u in zip("ABC", PAPER_PID_U)], axis=0)
    J = np.where(ok, m["objective"], np.inf)
    i = int(np.argmin(J))
    return i, ok


def choose_pid_gains(T=20.0, dt=1e-3, log=None):
    """Run the two-stage grid search; returns dict(Kp, Ki, Kd, objective, metrics).

    log: optional callable given one line per stage (the script prints them).
    """
    kp, ki, kd = np.geomspace(10, 1e4, 13), np.concatenate([[0.0], np.geomspace(1, 3e3, 8)]), np.geomspace(2, 400, 12)
    best = None
    for stage in range(2):
        G = np.meshgrid(kp, ki, kd, indexing="ij")
        Kp, Ki, Kd = (g.ravel() for g in G)
        m = evaluate_pid_grid(Kp, Ki, Kd, T=T, dt=dt)
        i, ok = _best(Kp, Ki, Kd, m)
        best = dict(Kp=float(Kp[i]), Ki=float(Ki[i]), Kd=float(Kd[i]), objective=float(m["objective"][i]),
                    metrics={k: float(v[i]) for k, v in m.items()}, feasible=int(ok.sum()), evaluated=len(Kp))
        if log is not None:
            log(f"stage {stage}: {len(Kp)} rollouts, {ok.sum()} within the voltage cap; best {best}")
        # refine: a finer log grid over one step of the coarse grid each side
        f = lambda v, lo: np.geomspace(max(v / 1.8, lo), v * 1.8, 7) if v > 0 else np.concatenate([[0.0], np.geomspace(0.5, 2, 3)])
        kp, ki, kd = f(best["Kp"], 1e-3), f(best["Ki"], 1e-3), f(best["Kd"], 1e-3)
    return best
