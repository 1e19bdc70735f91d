"""What a newcomer reads first (issue 13): `ukjax params`, `ukjax bounds` as a table (and
`--json` as before), progress lines of `reproduce` on a terminal only."""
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
