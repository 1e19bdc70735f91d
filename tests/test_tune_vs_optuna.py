"""benchmarks/tune_vs_optuna.py's Optuna part (issue 29's peer), as a smoke run: 4 trials at
T = 0.5 s. It checks ukjax's use of Optuna, not Optuna: each trial's J is ukjax's J of the same
rollout that ``simulate`` runs, the box is the benchmark's, and the best is no worse than the start."""
import importlib.util
import math
from pathlib import Path

import pytest

pytest.importorskip("optuna")
pytest.importorskip("cmaes")  # CmaEsSampler needs it; optuna does not install it

from ukjax import default_params, objective, simulate  # noqa: E402
from ukjax.sim import Config  # noqa: E402
from ukjax.tune import DEFAULT_TUNED  # noqa: E402

T, T_S, TRIALS = 0.5, 0.25, 4  # t_s < T (sim.check_run)


@pytest.fixture(scope="module")
def bench():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "tune_vs_optuna.py"
    spec = importlib.util.spec_from_file_location("tune_vs_optuna", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_optuna_trials_are_ukjax_rollouts(bench):
    # the start is trial 0 (4 trials in a box of e^+-3 need not beat it; the samplers are not
    # under test), so best <= start holds through the same path as every trial
    r = bench.run_optuna("cmaes", TRIALS, T=T, t_s=T_S, enqueue_start=True)
    assert r["rollouts"] == len(r["trials"]) == TRIALS
    assert math.isfinite(r["best_J"]) and r["best_J"] <= r["J_start"]
    # the same setting, built here from the brief, not from the benchmark's helper
    p = default_params("circle", U_max=24.0, t_s=T_S)
    cfg = Config(controller="arc", T=T, dt=1e-3, control_period=0.002, delay=1)
    start = p._asdict()
    assert r["trials"][0]["gains"] == {n: start[n] for n in DEFAULT_TUNED["arc"]}
    assert r["trials"][0]["J"] == pytest.approx(r["J_start"], rel=1e-12)
    for trial in (r["trials"][1], r["trials"][-1]):
        gains = trial["gains"]
        assert set(gains) == set(DEFAULT_TUNED["arc"])
        for n, v in gains.items():  # within start * e^-3 .. start * e^3
            assert abs(math.log(v / start[n])) <= 3.0 + 1e-12
        J = float(objective(simulate(cfg, p._replace(**gains)).metrics))
        assert J == pytest.approx(trial["J"], rel=1e-9)
    assert float(objective(simulate(cfg, p).metrics)) == pytest.approx(r["J_start"], rel=1e-9)
    best = r["best_resimulated"]
    assert best["objective"] == pytest.approx(r["best_J"], rel=1e-9)
    assert isinstance(best["chattering"], bool) and math.isfinite(best["U_tv"])
