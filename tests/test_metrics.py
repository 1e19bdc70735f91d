"""Settling metrics (t_settle, overshoot, settled) against the recorded error on the step grid."""
import jax
import numpy as np
import pytest

from ukjax import xla
from ukjax import rollout
from ukjax.params import default_params
from ukjax.sim import Config


def _from_record(t, en, band, T):
    out = np.where(en > band)[0]
    if len(out) == 0:
        t_settle = 0.0
    else:
        t_settle = min(t[out[-1]] + (t[1] - t[0]), T)
    inside = np.where(en <= band)[0]
    overshoot = float(np.max(en[inside[0]:])) if len(inside) else 0.0
    return t_settle, overshoot, bool(en[-1] <= band)


@pytest.mark.parametrize("controller,band", [("arc", 1e-3), ("pid", 1e-3), ("pid", 1e-4), ("arc", 1.0)])
def test_settling_metrics_match_the_recorded_error(controller, band):
    cfg = Config(T=3.0, controller=controller, record_every=1)
    p = default_params("circle", settle_band=band)
    m, rec = xla.jit(rollout, static_argnums=0)(cfg, p)
    t, e = np.asarray(rec.t), np.asarray(rec.e)
    en = np.hypot(e[0], e[1]) if e.shape[0] == 2 else np.hypot(e[:, 0], e[:, 1])
    ts, ov, settled = _from_record(t, en, band, 3.0)
    np.testing.assert_allclose(float(m["t_settle"]), ts, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(float(m["overshoot"]), ov, rtol=1e-12, atol=1e-15)
    assert bool(m["settled"]) == settled
    if not settled:
        assert float(m["t_settle"]) == 3.0
