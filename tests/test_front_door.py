"""Issue 33's refusals, listing and progress: a t_s refusal names the way out, bounds takes a
hardware gains file (and says in one line what Theorem 1 leaves out), `ukjax list` names what
ships, progress lines appear on a terminal only."""
import io
import json
import math
import tomllib

import numpy as np
import pytest

from ukjax import specs
from ukjax.cli import main


def _main(argv, capsys):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


class _Tty(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.parametrize("argv,way_out", [
    (["simulate", "--T", "2"], "--set t_s=1 "),
    (["tune", "--T", "1"], "--set t_s=0.5 "),
    (["bounds", "--T", "1"], "--set t_s=0.5 "),
    (["reproduce", "--T", "1"], "give it a --T above 2"),
])
def test_a_run_shorter_than_t_s_is_refused_with_the_way_out(argv, way_out, tmp_path, capsys):
    out = tmp_path / "o"
    extra = [] if argv[0] == "bounds" else ["--out", str(out)]
    code, _, err = _main(argv + extra, capsys)
    assert code == 2 and len(err.splitlines()) == 1
    assert "t_s must be smaller than T" in err and way_out in err, err
    assert not out.exists()


def test_a_sweep_spec_shorter_than_t_s_names_its_fixed_table(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text("[sweep]\nT = 1.0\n[grid]\nk_a = [1.0, 2.0]\n")
    code, _, err = _main(["sweep", str(spec), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "[fixed] table a smaller t_s (e.g. t_s = 0.5)" in err, err


def test_bounds_takes_a_hardware_gains_file_and_says_what_theorem_1_leaves_out(capsys):
    from ukjax import bounds as core
    from ukjax.params import default_params
    short = ["--T", "0.4", "--set", "t_s=0.2", "--json"]
    code, out, err = _main(["bounds", "--gains", "circle_arc_24V_tc1ms", *short], capsys)
    assert code == 0, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("ukjax bounds: warning: Theorem 1 assumes neither saturation")
    for what in ("U_max = 24 V", "control_period = 0.001 s and delay 1", "noise_q = 0.0001", "noise_v = 0.001"):
        assert what in lines[0], what
    got = json.loads(out)
    # the same numbers as the theorem for those gains in the continuous, unlimited, noiseless loop,
    # computed here from the file's values directly
    data = json.loads(open(specs.gains_file("circle_arc_24V_tc1ms")).read())
    gains = {k: v for k, v in data["params"].items() if k not in ("U_max", "noise_q", "noise_v")}
    p = default_params("circle", t_s=0.2, **gains)
    want = core.compute_bounds(p, "circle", T=0.4)
    assert got["params"]["k_c"] == pytest.approx(gains["k_c"], rel=1e-15)
    for key in ("R", "d_r", "kappa_1", "xi_1"):
        assert got["theorem_1"][key] == pytest.approx(want["theorem_1"][key], rel=1e-12), key
    # the defaults, unlimited: no line
    code, _, err = _main(["bounds", *short], capsys)
    assert code == 0 and err == ""


def _rollouts(path):
    """The number of rollouts of a spec, counted from its TOML (grid lists or {num}, [random] n)."""
    data = tomllib.loads(open(path, encoding="utf-8").read())
    n = 1
    for v in data.get("grid", {}).values():
        n *= len(v) if isinstance(v, list) else int(v["num"])
    return n * int(data.get("random", {}).get("n", 1))


def test_list_names_every_shipped_spec_and_gains_file(capsys):
    code, out, _ = _main(["list"], capsys)
    assert code == 0
    for name in specs.known_specs() + specs.known_gains():
        assert name.rsplit(".", 1)[0] in out, name
    code, out, _ = _main(["list", "--json"], capsys)
    data = json.loads(out)
    assert [s["name"] + ".toml" for s in data["specs"]] == list(specs.known_specs())
    for s in data["specs"]:
        assert s["rollouts"] == _rollouts(s["path"]) == int(np.prod(list(s["axes"].values()))), s["name"]
    assert {g["name"] + ".json" for g in data["gains"]} == set(specs.known_gains())
    for g in data["gains"]:
        raw = json.loads(open(g["path"]).read())
        assert g["controller"] == raw["controller"] and g["hardware"] == raw["hardware"]
        assert g["U_max"] == raw["params"]["U_max"] and math.isfinite(g["U_max"])


def test_simulate_and_compare_show_progress_on_a_terminal_only(tmp_path, capsys, monkeypatch):
    import sys
    short = ["simulate", "--T", "0.2", "--set", "t_s=0.1"]
    code, _, err = _main(short + ["--out", str(tmp_path / "a")], capsys)
    assert code == 0 and err == ""  # not a terminal: nothing
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert main(short + ["--out", str(tmp_path / "b")]) == 0
    lines = tty.getvalue().splitlines()
    assert lines[0].startswith("ukjax simulate: [1/2] simulating 0.2 s") and "[2/2] drawing the figures" in lines[1]
    assert any("drew path.png" in ln for ln in lines)
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "c")]) == 0
    assert "ukjax compare: [2/2] drawing compare.png" in tty.getvalue()
    monkeypatch.setattr(sys, "stderr", _Tty())
    assert main(short + ["--no-progress", "--out", str(tmp_path / "d")]) == 0
    assert sys.stderr.getvalue() == ""
