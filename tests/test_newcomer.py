"""What a newcomer reads first (issue 13): `ukjax params`, `ukjax bounds` as a table (and
`--json` as before), progress lines of `reproduce` on a terminal only; the paper figures (ideal
path on top, zoom beside the curve, labelled t_s, alpha-tilde)."""
import io
import json

import pytest

from ukjax import params as P
from ukjax.app import bounds_table, progress
from ukjax.cli import main


def _main(argv, capsys):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_param_info_names_every_field():
    assert set(P.PARAM_INFO) == set(P.PARAM_NAMES)
    for name, (unit, desc) in P.PARAM_INFO.items():
        assert unit and desc, name


def test_params_lists_every_name_unit_default_and_user(capsys):
    code, out, _ = _main(["params"], capsys)
    assert code == 0
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.strip()}
    for name in P.PARAM_NAMES:
        assert name in lines, name
        assert P.PARAM_INFO[name][0] in lines[name]
    assert "pid" in lines["Kp"] and "arc" in lines["k_a"] and "plant" in lines["m"]
    assert "circle" in out and "square" in out and "unicycle" in out
    code, out, _ = _main(["params", "--json"], capsys)
    rows = {r["name"]: r for r in json.loads(out)}
    assert rows["x0"]["default"] == {"circle": 1.05, "square": 1.1, "unicycle": 1.0}
    assert rows["U_max"]["default"]["circle"] is None and rows["U_max"]["unit"] == "V"
    assert rows["k_c"]["used_by"] == "arc" and rows["Ki"]["used_by"] == "pid"


@pytest.fixture(scope="module")
def bounds_outputs():
    import contextlib
    res = {}
    for key, extra in (("table", []), ("json", ["--json"])):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["bounds", "--T", "0.5", "--set", "t_s=0.2", "--check", *extra]) == 0
        res[key] = buf.getvalue()
    return res


def test_bounds_table_verdict_first_with_units(bounds_outputs):
    out = bounds_outputs["table"]
    lines = out.splitlines()
    assert lines[0].startswith("verdict: Assumption 3 holds")
    assert "rerun with --T 390 to test it" in out  # the ultimate bound is untested at T = 0.5 s
    assert len(lines) < 40
    for needle in ("rho_c (21)", "d(r) (48)", "T(d_bar, r) (49, corrected)", "underline-d / lam",
                   "max ||psi|| =", "measured (--check)"):
        assert needle in out, needle
    row = next(ln for ln in lines if ln.startswith("tracking-error bound"))
    assert " m " in row  # units


def test_bounds_json_keeps_the_keys(bounds_outputs):
    d = json.loads(bounds_outputs["json"])
    assert d["assumption_3"]["rho_c"] < 0 and d["theorem_1"]["R"] > 0
    assert {"d_r", "d_underline", "T_d_bar_r"} <= set(d["theorem_1"])
    assert {"uub", "ub_holds", "verdict"} <= set(d["check"])
    # the table is made from the same dict
    assert bounds_table.bounds_table(d).splitlines()[0] == bounds_outputs["table"].splitlines()[0]


def test_bounds_table_without_check_and_suggested_T():
    assert bounds_table.suggested_T(353.7) == 390
    assert bounds_table.suggested_T(2.0) == 10
    res = {"trajectory": "circle", "T": 20.0, "dt": 1e-3, "params": {},
           "assumption_3": {"rho_c": -1.5, "holds": False}, "theorem_1": None}
    out = bounds_table.bounds_table(res)
    assert out.startswith("verdict: Assumption 3 fails") and "no bound" in out


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_only_on_a_terminal(capsys):
    assert not progress.wanted(False, io.StringIO())
    assert progress.wanted(False, _Tty()) and not progress.wanted(True, _Tty())
    assert progress.stages("x", 2, enabled=False) is None
    stage = progress.stages("reproduce", 2)
    stage("one")
    stage("two")
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("ukjax reproduce: [1/2] one (") and err[1].startswith("ukjax reproduce: [2/2] two")


def test_tune_bar_only_on_a_terminal_and_not_with_no_progress(monkeypatch):
    """tune's tqdm bar: on a terminal unless --no-progress (or not process 0), never on a pipe."""
    import sys
    from ukjax.app import tune as app_tune
    from ukjax.cli import build_parser
    monkeypatch.setattr(sys, "stderr", _Tty())
    assert app_tune._Bar(3).bar is not None
    assert app_tune._Bar(3, enabled=False).bar is None
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert app_tune._Bar(3).bar is None
    args = build_parser().parse_args(["tune", "--out", "x", "--no-progress"])
    assert args.no_progress is True


@pytest.mark.slow
def test_reproduce_prints_a_line_per_stage_on_a_terminal(tmp_path, capsys, monkeypatch):
    """Progress goes to stderr (stdout keeps the one result line); quiet with --no-progress."""
    import sys
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    code, out, err = _main(["reproduce", "--T", "2.1", "--no-sweep", "--out", str(tmp_path / "r")], capsys)
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if ln.startswith("ukjax reproduce: [")]
    n = len(lines)
    assert lines[0].startswith(f"ukjax reproduce: [1/{n}] circle, ARC") and f"[{n}/{n}]" in lines[-1]
    assert any("Theorem 1" in ln for ln in lines)
    assert out.strip().startswith("wrote ")


# --- the paper figures a newcomer looks at (issue 13), on a synthetic record ---

def _record(T=12.0, n=1201):
    import numpy as np
    t = np.linspace(0.0, T, n)
    x_d = np.stack([1 + 0.5 * np.cos(t), 0.5 + 0.5 * np.sin(t), 0 * t], axis=1)
    q = x_d + 0.05 * np.exp(-3 * t)[:, None]
    U = np.stack([10 * np.sin(t + k) for k in range(3)], axis=1)
    return dict(t=t, q=q, x_d=x_d, e=q - x_d, U=U, alpha=0.1 + 0.01 * t[:, None], t_s=2.0)


def test_paper_figures_ideal_on_top_zoom_beside_ts_labelled_alpha_tilde():
    import numpy as np

    from ukjax.app import plots
    rec = _record()
    recs = {"arc": rec, "pid": dict(rec, q=rec["q"] + 0.01)}
    fig = plots.path_figure(recs)  # figs 2, 10: the ideal path dashed, above both robots' paths
    ax = fig.axes[0]
    ideal = next(ln for ln in ax.lines if ln.get_label() == "ideal trajectory")
    assert ideal.get_linestyle() not in ("-", "None")  # dashed
    robots = [ln for ln in ax.lines if ln.get_label() in ("adaptive robust control", "PID control")]
    assert all(ideal.get_zorder() > ln.get_zorder() for ln in robots)
    plots.close(fig)
    fig = plots.axis_figure(recs, 0, zoom=(0.0, 1.5))  # fig 3: the zoom is a panel of its own
    main_ax, zoom = fig.axes
    a, b = main_ax.get_position(), zoom.get_position()
    assert a.x1 < b.x0  # beside the curve, not over it
    assert all(t.get_fontsize() >= 10 for t in zoom.get_xticklabels() + zoom.get_yticklabels())
    plots.close(fig)
    fig = plots.error_figure(recs, t_s=2.0)  # figs 6, 13: the t_s line is labelled on both panels
    for ax in fig.axes:
        vlines = [ln for ln in ax.lines if np.allclose(ln.get_xdata(), 2.0)]
        assert vlines and "$t_s$ = 2 s" in vlines[0].get_label()
        assert any(t.get_text() == "$t_s$ = 2 s" for t in ax.texts)
    plots.close(fig)
    fig = plots.alpha_figure(rec)  # fig 7: title and axis name the same quantity, alpha-tilde
    ax = fig.axes[0]
    assert r"\tilde\alpha" in ax.get_title() and r"\tilde\alpha" in ax.get_ylabel()
    plots.close(fig)


def test_limited_voltage_zoom_stays_inside_a_short_run():
    import numpy as np

    from ukjax.app import plots
    rec = _record(T=4.0, n=401)
    fig = plots.limited_voltage_figure({"ARC": rec, "PID": rec}, U_max=24.0)  # zoom asked at 10 s
    zoom = fig.axes[1]
    drawn = [ln for ln in zoom.lines if len(ln.get_xdata()) > 2]
    assert len(drawn) == 2
    for ln in drawn:
        x = np.asarray(ln.get_xdata())
        assert 0.0 <= x.min() and x.max() <= 4.0
    plots.close(fig)
