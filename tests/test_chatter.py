"""Issue 28: U_tv against the record by NumPy, the chattering flag on the hardware rows, J's ranking
of a chatter-free setting above the paper's gains there, U_rms, and the lost flag (the PID that
winds up at 24 V), with the one warning line simulate prints for it."""
import json
import math

import numpy as np
import pytest

from ukjax import metrics as M
from ukjax import sim
from ukjax.objective import Weights, objective
from ukjax.params import default_params

HW = dict(U_max=24.0, noise_q=1e-4, noise_v=1e-3)


def _run(controller="arc", T=8.0, Tc=0.005, delay=1, anti_windup="none", record_every=None, **over):
    p = default_params("circle", **over)
    cfg = sim.Config(controller=controller, T=T, dt=1e-3, control_period=Tc, delay=delay, anti_windup=anti_windup)
    if record_every is None:
        record_every = cfg.steps_per_sample if Tc else 1
    return sim.simulate(cfg, p, record_every=record_every), p


def _tv_numpy(t, U, t_s, T):
    """Total variation per second after t_s, mean over the wheels, of the rows of U at t >= t_s."""
    keep = t >= t_s - 1e-9
    return np.abs(np.diff(U[keep], axis=0)).sum() / U.shape[1] / (T - t_s)


@pytest.mark.parametrize("Tc", [0.002, 0.005])
def test_u_tv_is_the_total_variation_of_the_held_samples(Tc):
    """Sampled: every held sample is recorded; the last record is the command at T, which no hold follows."""
    res, p = _run(T=3.0, Tc=Tc, t_s=1.0, **HW)
    t, U = res.record["t"], res.record["U"]
    assert np.allclose(np.diff(t), Tc)  # one row per hold
    want = _tv_numpy(t[:-1], U[:-1], 1.0, 3.0)
    assert res.metrics["U_tv"] == pytest.approx(want, rel=1e-12)
    assert res.metrics["U_tv"] > 0


@pytest.mark.parametrize("limit", [math.inf, 24.0])
def test_u_tv_of_continuous_control_is_taken_on_the_grid(limit):
    res, p = _run(T=3.0, Tc=0.0, delay=0, t_s=1.0, U_max=limit)
    t, U = res.record["t"], res.record["U"]
    assert res.metrics["U_tv"] == pytest.approx(_tv_numpy(t, U, 1.0, 3.0), rel=1e-10)
    assert res.metrics["hardware"] == math.isfinite(limit)


def test_u_rms_is_the_wheels_rms_together():
    res, _ = _run(T=2.0, Tc=0.002, t_s=0.5, **HW)
    m = res.metrics
    assert m["U_rms"] == pytest.approx(math.sqrt((m["U_A_rms"] ** 2 + m["U_B_rms"] ** 2 + m["U_C_rms"] ** 2) / 3), rel=1e-12)


@pytest.mark.parametrize("Tc", [0.001, 0.005])
def test_chattering_flag_and_objective_ranking_on_the_hardware_rows(Tc):
    """At 24 V, one sample of delay and encoder-like noise: the paper's gains chatter, eps = 0.05 and
    the PID with freeze do not; default J ranks eps = 0.05 above the paper's gains."""
    paper, _ = _run(Tc=Tc, **HW)
    smooth, _ = _run(Tc=Tc, eps=0.05, **HW)
    pid, _ = _run("pid", Tc=Tc, anti_windup="freeze", **HW)
    assert paper.metrics["chattering"] and not smooth.metrics["chattering"] and not pid.metrics["chattering"]
    # the definition, from the metrics: mean change per update against a tenth of the peak
    for r in (paper, smooth, pid):
        m = r.metrics
        assert m["chattering"] == (m["U_tv"] * Tc > M.CHATTER_FRACTION * max(m["U_peak_ss"], M.CHATTER_FLOOR_V))
    assert paper.metrics["U_tv"] > 5 * smooth.metrics["U_tv"]
    assert smooth.metrics["objective"] < paper.metrics["objective"]
    assert not any(r.metrics["lost"] for r in (paper, smooth, pid))


def test_objective_of_the_metrics_is_the_reported_j():
    """ukjax.objective(metrics) with default weights is the J simulate reports, with and without hardware."""
    for kw in (dict(Tc=0.002, **HW), dict(Tc=0.0, delay=0)):
        res, _ = _run(T=2.0, t_s=0.5, **kw)
        m = res.metrics
        assert float(objective(m)) == m["objective"]
        no_tv = float(objective(m, Weights(w_tv=0.0)))
        if m["hardware"]:
            assert m["objective"] == pytest.approx(no_tv + m["U_tv"] / 100.0, rel=1e-12)
        else:  # continuous without a limit: the J it always had, to the bit
            assert m["objective"] == no_tv


def test_a_pid_that_winds_up_at_24_v_is_lost():
    wound, _ = _run("pid", T=10.0, Tc=0.0, delay=0, U_max=24.0)
    frozen, _ = _run("pid", T=10.0, Tc=0.0, delay=0, anti_windup="freeze", U_max=24.0)
    size = sim.path_size(sim.Config().constraint, 10.0)
    assert size == pytest.approx(0.5, rel=1e-5)  # the circle's radius
    assert wound.metrics["e_max"] > M.LOST_FRACTION * size and wound.metrics["lost"]
    assert not wound.metrics["diverged"]
    assert frozen.metrics["e_max"] < M.LOST_FRACTION * size and not frozen.metrics["lost"]


def test_simulate_warns_once_for_a_lost_run_and_never_for_a_normal_one(tmp_path, capsys):
    from ukjax.app import report
    assert report.run_simulate_cmd(str(tmp_path / "ok"), T=0.05, set=["t_s=0.01"]) == 0
    assert capsys.readouterr().err == ""
    assert report.run_simulate_cmd(str(tmp_path / "lost"), controller="pid", T=6.0, set=["U_max=24"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "left the path" in err[0] and "--anti-windup freeze" in err[0]
    m = json.load(open(tmp_path / "lost" / "metrics.json"))
    assert m["lost"] is True and m["diverged"] is False


@pytest.mark.parametrize("name", ["circle_arc_24V_tc5ms", "circle_arc_24V_tc1ms", "circle_pid_24V_tc5ms"])
def test_the_shipped_tuned_gains_do_not_chatter(name):
    """Issue 29: the gains ukjax ships for 24 V hardware (tuned by CMA-ES on the J with its U_tv
    term) keep the motor's voltage smooth on the nominal plant, over the run they were tuned on."""
    from ukjax import specs
    from ukjax.app import common
    path = specs.gains_file(name)
    ctrl, values = common.read_gains(path)
    hw = common.resolve_hardware(path)
    cfg = sim.Config(controller=ctrl, T=20.0, dt=1e-3, **hw)
    m = sim.simulate(cfg, default_params("circle", **values)).metrics
    assert m["hardware"] and not m["chattering"] and not m["lost"] and not m["diverged"]
    assert m["U_tv"] * hw["control_period"] < M.CHATTER_FRACTION * max(m["U_peak_ss"], M.CHATTER_FLOOR_V)
