"""Issue 10 through the shell: simulate, sweep and bounds with the hardware settings (voltage
limit, sampled control, delay, measurement noise): recorded settings, bad values (one line, exit
2, nothing written), gains files that carry "hardware", sweep specs, and the noise seed."""
import dataclasses
import json
import math

import jax
import numpy as np
import pytest

from ukjax import xla
from ukjax import sweep as core
from ukjax.app import sweep as app_sweep
from ukjax.cli import main
from ukjax.params import default_params
from ukjax.sim import Config, rollout, simulate

T = "0.5"
SHORT = ["--T", T, "--set", "t_s=0.25"]
HW = ["--set", "U_max=24", "--control-period", "0.002", "--delay", "1"]
FLOATS = ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max", "U_A_rms", "U_B_rms", "U_C_rms",
          "U_peak", "alpha_max", "U_peak_ss", "U_cmd_peak", "sat_frac", "U_excess2", "objective")


def _main(argv, capsys):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _metrics(path):
    return json.loads((path / "metrics.json").read_text())


@pytest.fixture(scope="module")
def hw_run(tmp_path_factory):
    """simulate --set U_max=24 --control-period 0.002 --delay 1 (T = 0.5 s): the metrics.json."""
    out = tmp_path_factory.mktemp("hw") / "run"
    assert main(["simulate", *SHORT, *HW, "--out", str(out)]) == 0
    return _metrics(out)


def test_simulate_records_the_hardware_settings(hw_run):
    c = hw_run["config"]
    assert c["hardware"] == {"control_period": 0.002, "delay": 1, "saturation": "hard", "anti_windup": "none"}
    assert c["params"]["U_max"] == 24.0 and c["params"]["noise_q"] == 0.0
    assert hw_run["U_peak"] <= 24.0 + 1e-9 and hw_run["U_cmd_peak"] > 24.0
    assert 0.0 < hw_run["sat_frac"] <= 1.0 and hw_run["U_excess2"] > 0.0
    assert hw_run["chattering"] is False and hw_run["diverged"] is False


def test_simulate_without_hardware_records_no_limit_as_null(tmp_path, capsys):
    code, out, err = _main(["simulate", *SHORT, "--out", str(tmp_path / "o")], capsys)
    assert code == 0 and err == ""
    m = _metrics(tmp_path / "o")
    assert m["config"]["params"]["U_max"] is None  # inf is written as null
    assert m["config"]["hardware"] == {"control_period": 0.0, "delay": 0, "saturation": "hard", "anti_windup": "none"}
    assert m["sat_frac"] == 0.0 and m["U_excess2"] == 0.0 and m["U_cmd_peak"] == m["U_peak"]


BAD = [
    (["--control-period", "0.0015"], "whole multiple of the step"),
    (["--control-period", "0.003"], "T must be a whole multiple of control_period"),
    (["--control-period", "-0.002"], "control_period must be"),
    (["--control-period", "0.002", "--delay", "-1"], "delay must be an integer >= 0"),
    (["--delay", "1"], "delay needs sampled control"),
    (["--set", "U_max=0"], "U_max must be > 0"),
    (["--set", "U_max=-24"], "U_max must be > 0"),
    (["--set", "U_max=nan"], "U_max"),
    (["--control-period", "0.002", "--set", "noise_q=-1e-4"], "noise_q"),
    (["--control-period", "0.002", "--set", "noise_v=-1e-3"], "noise_v"),
    (["--set", "noise_q=1e-4"], "need sampled control"),
    (["--set", "noise_v=1e-3"], "need sampled control"),
    (["--control-period", "0.002", "--set", "noise_seed=1.5"], "noise_seed must be an integer"),
]


@pytest.mark.parametrize("flags,words", BAD)
def test_simulate_bad_hardware_values(tmp_path, capsys, flags, words):
    out = tmp_path / "never"
    code, stdout, err = _main(["simulate", *SHORT, *flags, "--out", str(out)], capsys)
    assert code == 2 and stdout == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("ukjax simulate: error: ") and words in lines[0], err
    assert not out.exists()


def test_gains_file_with_hardware_reproduces_the_run(tmp_path, capsys, hw_run):
    g = tmp_path / "gains.json"
    g.write_text(json.dumps({"controller": "arc", "params": {"U_max": 24.0},
                             "hardware": {"control_period": 0.002, "delay": 1, "saturation": "hard",
                                          "anti_windup": "none"}}))
    code, _, err = _main(["simulate", *SHORT, "--gains", str(g), "--out", str(tmp_path / "o")], capsys)
    assert code == 0 and err == ""
    m = _metrics(tmp_path / "o")
    assert m["config"] == hw_run["config"]
    for k in FLOATS:
        assert m[k] == hw_run[k], k
    # a flag overrides the file's setting
    code, _, err = _main(["simulate", *SHORT, "--gains", str(g), "--delay", "0", "--out", str(tmp_path / "d0")], capsys)
    assert code == 0, err
    m0 = _metrics(tmp_path / "d0")
    assert m0["config"]["hardware"]["delay"] == 0 and m0["config"]["hardware"]["control_period"] == 0.002
    assert m0["e_rms"] != hw_run["e_rms"]


def test_gains_file_with_bad_hardware(tmp_path, capsys):
    g = tmp_path / "gains.json"
    g.write_text(json.dumps({"controller": "arc", "params": {}, "hardware": {"control_period": 0.0015}}))
    out = tmp_path / "never"
    code, _, err = _main(["simulate", *SHORT, "--gains", str(g), "--out", str(out)], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "whole multiple of the step" in err
    assert not out.exists()


# --- sweep ---

SPEC_U = """
[sweep]
T = 0.5
control_period = 0.002
delay = 1
[fixed]
t_s = 0.25
[grid]
U_max = [24.0, inf]
"""


def test_sweep_spec_with_control_period_and_a_grid_over_U_max(tmp_path, capsys, hw_run):
    spec = tmp_path / "u.toml"
    spec.write_text(SPEC_U)
    code, out, err = _main(["sweep", str(spec), "--out", str(tmp_path / "s"), "--no-progress"], capsys)
    assert code == 0, err
    z = np.load(tmp_path / "s" / "results.npz")
    assert list(z["U_max"]) == [24.0, math.inf]
    for k in FLOATS:  # the row U_max = 24 is the simulate run above (same Config)
        assert z[k][0] == pytest.approx(hw_run[k], rel=1e-9, abs=1e-12), k
    assert z["U_peak"][0] <= 24.0 + 1e-9 and z["U_peak"][1] > 24.0 and z["sat_frac"][1] == 0.0
    assert z["chattering"].dtype == bool and z["diverged"].dtype == bool
    meta = json.loads((tmp_path / "s" / "meta.json").read_text())
    sw = meta["spec"]["sweep"]
    assert (sw["control_period"], sw["delay"], sw["voltage_limit"], sw["sensor_noise"]) == (0.002, 1, True, False)
    assert meta["n_chattering"] == 0
    header = (tmp_path / "s" / "results.csv").read_text().splitlines()[0].split(",")
    assert {"U_max", "U_peak_ss", "U_cmd_peak", "sat_frac", "U_excess2", "chattering", "diverged"} <= set(header)


def test_sweep_flags_override_the_spec():
    spec = core.parse_toml(SPEC_U, hardware={"delay": 0, "control_period": None, "saturation": "smooth"})
    assert (spec.cfg.control_period, spec.cfg.delay, spec.cfg.saturation) == (0.002, 0, "smooth")
    assert spec.cfg.voltage_limit and not spec.cfg.sensor_noise
    plain = core.parse_toml(SPEC_U.replace("control_period = 0.002\ndelay = 1\n", ""))
    assert not plain.cfg.sampled and plain.cfg.voltage_limit
    # defaults are left out of the fingerprint (sweeps made before issue 10 still resume)
    fp = lambda t: core.fingerprint(core.parse_toml(t), False)
    no_hw = SPEC_U.replace("control_period = 0.002\ndelay = 1\n", "").replace("[24.0, inf]", "[inf]")
    assert fp(no_hw) == fp(no_hw.replace("T = 0.5", "T = 0.5\ncontrol_period = 0.0\nsaturation = 'hard'"))
    assert fp(no_hw) != fp(no_hw.replace("T = 0.5", "T = 0.5\ncontrol_period = 0.002"))


SPEC_STATIC = """
[sweep]
T = 0.5
delay = 1
[fixed]
t_s = 0.25
U_max = 24.0
[grid]
k_c = [5.0, 6.0]
control_period = [0.002, 0.001]
"""


def test_static_grid_axes_parse_into_groups():
    spec = core.parse_toml(SPEC_STATIC)
    assert spec.axes == ("control_period", "k_c") and spec.static == ("control_period",)
    assert spec.swept == ("k_c",) and spec.shape == (2, 2) and spec.group_size == 2
    assert [c.control_period for c in spec.groups] == [0.001, 0.002]  # list axes are sorted (issue 14)
    assert all(c.delay == 1 and c.voltage_limit for c in spec.groups)
    assert np.array_equal(core.row_values(spec, 0, 4), [[5.0], [6.0], [5.0], [6.0]])
    assert app_sweep.chunk_ranges(spec, 1) == [(0, 1), (1, 2), (2, 3), (3, 4)]
    assert app_sweep.chunk_ranges(spec, 4) == [(0, 2), (2, 4)]  # cut at the group boundary
    assert core.sensitivity_params(spec) == ("k_c",)


@pytest.mark.parametrize("text,hardware,words", [
    (SPEC_STATIC, {"control_period": 0.002}, "--control-period conflicts with the spec's [grid] axis"),
    (SPEC_STATIC.replace("delay = 1", "delay = 1\ncontrol_period = 0.002"), None, "both a [sweep] setting and a [grid] axis"),
    (SPEC_STATIC.replace("[0.002, 0.001]", "[0.002, 0.0015]"), None, "whole multiple of the step"),
    (SPEC_STATIC.replace("[0.002, 0.001]", "[0.0, 0.002]"), None, "delay needs sampled control"),
    (SPEC_STATIC.replace("[0.002, 0.001]", "[0.002, -0.001]"), None, "values must be >= 0"),
    (SPEC_STATIC.replace("control_period = [0.002, 0.001]", "delay = [0.0, 0.5]").replace("delay = 1", "control_period = 0.002"),
     None, "whole numbers"),
    (SPEC_STATIC.replace("U_max = 24.0", "noise_q = 1e-4").replace("[0.002, 0.001]", "[0.002]").replace("delay = 1", ""),
     None, None),  # fine: every group samples
    (SPEC_STATIC.replace("U_max = 24.0", "noise_q = 1e-4").replace("delay = 1\n", ""), {"control_period": None}, None),
    (SPEC_U.replace("control_period = 0.002\ndelay = 1\n", "").replace("U_max = [24.0, inf]", "noise_v = [0.0, 1e-3]"),
     None, "needs sampled control"),
    (SPEC_U.replace("U_max = [24.0, inf]", "U_max = [24.0, 0.0]"), None, "U_max must be > 0"),
    (SPEC_U.replace("U_max = [24.0, inf]", "noise_seed = [0.0, 1.5]"), None, "noise_seed must be an integer"),
    (SPEC_U + "[random]\nn = 2\nnoise_seed = {uniform = [0, 5]}\n", None, "[random] noise_seed"),
    (SPEC_U.replace("[fixed]", "[fixed]\ndelay = 1"), None, "static setting"),
])
def test_sweep_bad_hardware_specs(text, hardware, words):
    if words is None:
        core.parse_toml(text, hardware=hardware)
        return
    with pytest.raises(ValueError) as err:
        core.parse_toml(text, hardware=hardware)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_sweep_over_control_period_runs_one_config_per_group(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC_STATIC)
    code, _, err = _main(["sweep", str(spec), "--out", str(tmp_path / "s"), "--no-progress", "--chunk", "1"], capsys)
    assert code == 0, err
    z = np.load(tmp_path / "s" / "results.npz")
    assert list(z["axes"]) == ["control_period", "k_c"] and z["e_rms"].shape == (2, 2)
    # every row is its own simulate run (noiseless: the row index does not matter)
    p0 = default_params("circle", t_s=0.25, U_max=24.0)
    for i, Tc in enumerate((0.001, 0.002)):  # the axis is sorted
        for j, k_c in enumerate((5.0, 6.0)):
            cfg = Config(T=0.5, control_period=Tc, delay=1)
            m = simulate(cfg, p0._replace(k_c=k_c)).metrics
            assert z["e_rms"][i, j] == pytest.approx(m["e_rms"], rel=1e-9)
            assert z["U_A_rms"][i, j] == pytest.approx(m["U_A_rms"], rel=1e-9)
    assert z["e_rms"][0, 0] != z["e_rms"][1, 0]
    # --chunk 1 on 2 devices: 2 rows a chunk, one chunk per group; resume after losing one
    (tmp_path / "s" / "chunks" / "chunk_000001.npz").unlink()
    code, _, err = _main(["sweep", str(spec), "--out", str(tmp_path / "s"), "--no-progress", "--resume"], capsys)
    assert code == 0 and "1 of 2 chunks already done" in err
    z2 = np.load(tmp_path / "s" / "results.npz")
    for k in FLOATS:
        assert np.array_equal(z[k], z2[k]), k


# --- noise ---

NOISE = dict(noise_q=1e-4, noise_v=1e-3)


@pytest.fixture(scope="module")
def noisy():
    cfg = Config(T=0.5, control_period=0.002)
    p = default_params("circle", t_s=0.25, **NOISE)
    run = xla.jit(lambda c, p, i: rollout(c, p, i)[0], static_argnums=0)
    return cfg, p, run


def test_noise_seed_same_seed_same_numbers_different_seed_different(noisy):
    cfg, p, _ = noisy
    a = simulate(cfg, p._replace(noise_seed=3.0)).metrics
    b = simulate(cfg, p._replace(noise_seed=3.0)).metrics
    c = simulate(cfg, p._replace(noise_seed=4.0)).metrics
    assert a == b
    assert a["e_rms"] != c["e_rms"] and a["U_A_rms"] != c["U_A_rms"]


def test_zero_noise_is_the_noiseless_sampled_run_to_the_last_bits(noisy):
    cfg, p, run = noisy
    quiet = p._replace(noise_q=0.0, noise_v=0.0, noise_seed=5.0)
    with_stage = run(dataclasses.replace(cfg, sensor_noise=True), quiet, 7)
    without = run(cfg, quiet, 0)
    for k in FLOATS[:-1]:  # to the last few bits (another program: see test_hardware's twin test)
        np.testing.assert_allclose(float(with_stage[k]), float(without[k]), rtol=4e-15, atol=0, err_msg=k)
    # and through the CLI: --set noise_q=0 is the noiseless sampled run
    assert simulate(cfg, quiet).metrics == simulate(cfg, p._replace(noise_q=0.0, noise_v=0.0)).metrics


def test_sweep_noise_is_keyed_by_the_global_rollout_index(tmp_path, capsys, noisy):
    cfg, p, run = noisy
    text = ("[sweep]\nT = 0.5\ncontrol_period = 0.002\n[fixed]\nt_s = 0.25\nnoise_q = 1e-4\nnoise_v = 1e-3\n"
            "[grid]\nnoise_seed = [3, 4]\nk_c = [5.0, 6.0]\n")
    spec = tmp_path / "n.toml"
    spec.write_text(text)
    outs = []
    for chunk in ("1", "2"):  # re-chunked: the same noise (XLA rounds batches of 2 and 4 rows
        # differently, by ~1e-16; another noise draw would move e_x_rms by ~3e-5)
        d = tmp_path / f"c{chunk}"
        code, _, err = _main(["sweep", str(spec), "--out", str(d), "--no-progress", "--chunk", chunk], capsys)
        assert code == 0, err
        outs.append(np.load(d / "results.npz"))
    for k in FLOATS:
        np.testing.assert_allclose(outs[0][k], outs[1][k], rtol=1e-12, atol=0, err_msg=k)
    z = outs[0]
    meta = json.loads((tmp_path / "c1" / "meta.json").read_text())
    assert meta["spec"]["sweep"]["sensor_noise"] is True
    for row, (seed, k_c) in enumerate([(3, 5.0), (3, 6.0), (4, 5.0), (4, 6.0)]):
        ref = run(dataclasses.replace(cfg, sensor_noise=True), p._replace(noise_seed=float(seed), k_c=k_c), row)
        i, j = divmod(row, 2)
        assert z["e_rms"][i, j] == pytest.approx(float(ref["e_rms"]), rel=1e-9), row
    assert z["e_rms"][0, 0] != z["e_rms"][1, 0]


# --- bounds ---

def test_bounds_notes_the_limit_in_one_line(capsys):
    code, out, err = _main(["bounds", "--set", "U_max=24", "--json"], capsys)
    assert code == 0 and json.loads(out)["theorem_1"] is not None
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("ukjax bounds: warning: Theorem 1 assumes neither saturation nor sampling")
    code, _, err = _main(["bounds"], capsys)
    assert code == 0 and err == ""
