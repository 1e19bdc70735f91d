"""Issue 35, item 7: an adversarial set of command lines, every one of which must be refused the
same way: exit status 2, exactly one line on stderr naming the problem ("ukjax CMD: error: ..."
or argparse's "ukjax CMD: error: ... (see --help)"), no traceback, nothing on stdout, and
nothing written anywhere (the test's whole folder, the working directory, is listed with sizes
and times before and after).

Classes: bad numbers (nan, inf, -0, 1e309, huge integers, empty strings, words, unicode) for every
numeric flag of every command; --set items; gains files (missing, folders, empty, binary,
non-finite JSON, bad hardware); sweep specs (missing, folders, empty, not TOML, bad tables,
values and heatmaps); output paths (files in place of folders, paths through a file, empty,
unwritable, dangling and looping links, names too long, NUL bytes); unknown and missing flags
and commands; conflicting flags; compare's inputs and labels.

They run in this process (ukjax.cli.main, as `ukjax` would call it): every case is refused
before any compute, so the set costs a few seconds.
"""
import json
import os

import pytest

from ukjax.cli import main
from tiny import TINY_SPEC

SIM = ["simulate", "--T", "0.1", "--set", "t_s=0.05"]
TUNE = ["tune", "--T", "0.1", "--set", "t_s=0.05", "--steps", "2"]
BOUNDS = ["bounds", "--T", "0.1", "--set", "t_s=0.05"]

GOOD_SPEC = TINY_SPEC  # tests/tiny.py


def _spec(old, new):
    assert old in GOOD_SPEC, old
    return GOOD_SPEC.replace(old, new)


#: spec files by name (SPEC:name in a case)
SPECS = {
    "good": GOOD_SPEC,
    "empty": "",
    "not_toml": "[sweep\nT = ",
    "no_grid": "[sweep]\nT = 0.1\n[fixed]\nt_s = 0.05\n",
    "T_nan": _spec("T = 0.1", "T = nan"),
    "T_inf": _spec("T = 0.1", "T = inf"),
    "T_neg": _spec("T = 0.1", "T = -0.1"),
    "T_zero": _spec("T = 0.1", "T = 0.0"),
    "T_str": _spec("T = 0.1", 'T = "0.1"'),
    "dt_zero": _spec("dt = 1e-3", "dt = 0.0"),
    "dt_nan": _spec("dt = 1e-3", "dt = nan"),
    "dt_not_dividing": _spec("dt = 1e-3", "dt = 7e-4"),
    "unknown_table": _spec("[fixed]", "[fixd]"),
    "unknown_sweep_key": _spec("dt = 1e-3", "dt = 1e-3\nhorizon = 3"),
    "unknown_param": _spec("k_b = [0.1, 0.2]", "k_q = [0.1, 0.2]"),
    "empty_axis": _spec("k_b = [0.1, 0.2]", "k_b = []"),
    "nan_axis": _spec("k_b = [0.1, 0.2]", "k_b = [0.1, nan]"),
    "inf_axis": _spec("k_b = [0.1, 0.2]", "k_b = [0.1, inf]"),
    "neg_gain": _spec("k_b = [0.1, 0.2]", "k_b = [-0.1, 0.2]"),
    "bool_axis": _spec("k_b = [0.1, 0.2]", "k_b = [true, false]"),
    "str_axis": _spec("k_b = [0.1, 0.2]", 'k_b = "0.1"'),
    "range_num_zero": _spec("k_b = [0.1, 0.2]", "k_b = {start = 0.1, stop = 0.2, num = 0}"),
    "range_num_huge": _spec("k_b = [0.1, 0.2]", "k_b = {start = 0.1, stop = 0.2, num = 99999999999999999999}"),
    "range_unknown_key": _spec("k_b = [0.1, 0.2]", "k_b = {start = 0.1, stop = 0.2, n = 3}"),
    "fixed_and_grid": _spec("t_s = 0.05", "t_s = 0.05\nk_a = 1.0"),
    "t_s_too_long": _spec("t_s = 0.05", "t_s = 5.0"),
    "heatmap_metric": _spec('metric = "e_rms"', 'metric = "e_rmss"'),
    "heatmap_axis": _spec('x = "k_a"', 'x = "k_c"'),
    "heatmap_same_axes": _spec('y = "k_b"', 'y = "k_a"'),
    "heatmap_name_dots": _spec('name = "map"', 'name = ".."'),
    "heatmap_name_slash": _spec('name = "map"', 'name = "../map"'),
    "heatmap_name_empty": _spec('name = "map"', 'name = ""'),
    "heatmap_name_glob": _spec('name = "map"', 'name = "m*p"'),
    "heatmap_name_unicode_space": _spec('name = "map"', 'name = "m\\u00a0p"'),
    "heatmap_unknown_key": _spec('name = "map"', 'name = "map"\ncolour = "red"'),
    "heatmaps_same_name": GOOD_SPEC + '[[heatmap]]\nx = "k_a"\ny = "k_b"\nmetric = "e_max"\nname = "map"\n',
    "random_n_zero": _spec("[grid]", "[random]\nn = 0\nm = {uniform = [9.0, 10.0]}\n[grid]"),
    "random_n_float": _spec("[grid]", "[random]\nn = 1.5\nm = {uniform = [9.0, 10.0]}\n[grid]"),
    "random_low_high": _spec("[grid]", "[random]\nn = 2\nm = {uniform = [10.0, 9.0]}\n[grid]"),
    "random_nan": _spec("[grid]", "[random]\nn = 2\nm = {uniform = [nan, 10.0]}\n[grid]"),
    "random_dist": _spec("[grid]", "[random]\nn = 2\nm = {cauchy = [9.0, 10.0]}\n[grid]"),
    "random_seed_str": _spec("[grid]", '[random]\nn = 2\nseed = "x"\nm = {uniform = [9.0, 10.0]}\n[grid]'),
    "hardware_delay_neg": _spec("dt = 1e-3", "dt = 1e-3\ncontrol_period = 5e-3\ndelay = -1"),
    "hardware_saturation": _spec("dt = 1e-3", 'dt = 1e-3\nsaturation = "soft"'),
    "controller": _spec("dt = 1e-3", 'dt = 1e-3\ncontroller = "lqr"'),
    "trajectory": _spec("dt = 1e-3", 'dt = 1e-3\ntrajectory = "triangle"'),
}

#: a word the refusal of each spec must name
SPEC_WORDS = {
    "empty": "[sweep]", "not_toml": "TOML", "no_grid": "[grid]", "T_nan": "T", "T_inf": "T", "T_neg": "T",
    "T_zero": "T", "T_str": "T", "dt_zero": "dt", "dt_nan": "dt", "dt_not_dividing": "dt", "unknown_table": "fixd",
    "unknown_sweep_key": "horizon", "unknown_param": "k_q", "empty_axis": "k_b", "nan_axis": "k_b", "inf_axis": "k_b",
    "neg_gain": "k_b", "bool_axis": "k_b", "str_axis": "k_b", "range_num_zero": "k_b", "range_num_huge": "rollouts",
    "range_unknown_key": "k_b", "fixed_and_grid": "k_a", "t_s_too_long": "t_s", "heatmap_metric": "e_rmss",
    "heatmap_axis": "k_c", "heatmap_same_axes": "[[heatmap]]", "heatmap_name_dots": "plain file name",
    "heatmap_name_slash": "plain file name", "heatmap_name_empty": "plain file name",
    "heatmap_name_glob": "plain file name", "heatmap_name_unicode_space": "plain file name",
    "heatmap_unknown_key": "colour", "heatmaps_same_name": "same name", "random_n_zero": "[random] n",
    "random_n_float": "[random] n", "random_low_high": "uniform", "random_nan": "uniform",
    "random_dist": "cauchy", "random_seed_str": "seed", "hardware_delay_neg": "delay",
    "hardware_saturation": "soft", "controller": "lqr", "trajectory": "triangle",
}

#: gains files by name (GAINS:name in a case); bytes are written as they are
GAINS = {
    "good": json.dumps({"controller": "arc", "params": {"k_a": 2.0}}),
    "empty": "",
    "binary": b"\x00\x01\x02\xff",
    "nan": '{"params": {"k_a": NaN}}',
    "infinity": '{"params": {"k_a": Infinity}}',
    "overflow": '{"params": {"k_a": 1e400}}',
    "negative": '{"params": {"k_a": -2.0}}',
    "string_value": '{"params": {"k_a": "2"}}',
    "null_value": '{"params": {"k_a": null}}',
    "unknown_param": '{"params": {"k_q": 2.0}}',
    "unknown_key": '{"prams": {"k_a": 2.0}}',
    "controller_mismatch": '{"controller": "pid", "params": {"k_p": 2.0}}',
    "delay_negative": '{"hardware": {"control_period": 0.005, "delay": -1}}',
    "delay_fraction": '{"hardware": {"control_period": 0.005, "delay": 1.5}}',
    "delay_bool": '{"hardware": {"control_period": 0.005, "delay": true}}',
    "period_string": '{"hardware": {"control_period": "5ms"}}',
    "period_nan": '{"hardware": {"control_period": NaN}}',
    "saturation_word": '{"hardware": {"saturation": "soft"}}',
    "hardware_unknown": '{"hardware": {"deley": 1}}',
    "list": "[1, 2, 3]",
    "number": "3",
}

CASES = [
    # ---- simulate: --T
    (SIM + ["--T", "nan"], "T"), (SIM + ["--T", "inf"], "T"), (SIM + ["--T", "-inf"], "T"),
    (SIM + ["--T", "-0"], "T"), (SIM + ["--T", "0"], "T"), (SIM + ["--T", "1e309"], "T"),
    (SIM + ["--T", ""], "--T"), (SIM + ["--T", " "], "--T"), (SIM + ["--T", "1e"], "--T"),
    (SIM + ["--T", "0x10"], "--T"), (SIM + ["--T", "1,5"], "--T"), (SIM + ["--T", "½"], "--T"),
    (SIM + ["--T", "1e6"], "simulate"), (SIM + ["--T", "0.04"], "t_s"),
    # ---- simulate: --dt
    (SIM + ["--dt", "nan"], "dt"), (SIM + ["--dt", "inf"], "dt"), (SIM + ["--dt", "0"], "dt"),
    (SIM + ["--dt", "-0"], "dt"), (SIM + ["--dt", "-1e-3"], "dt"), (SIM + ["--dt", "1e309"], "dt"),
    (SIM + ["--dt", ""], "--dt"), (SIM + ["--dt", "1e-300"], "simulate"), (SIM + ["--dt", "0.3"], "dt"),
    (SIM + ["--dt", "7e-4"], "dt"),
    # ---- simulate: hardware flags
    (SIM + ["--control-period", "nan"], "control_period"), (SIM + ["--control-period", "inf"], "control_period"),
    (SIM + ["--control-period", "-1e-3"], "control_period"), (SIM + ["--control-period", "1e9"], "control"),
    (SIM + ["--control-period", "1e309"], "control"), (SIM + ["--control-period", "1e-300"], "control"),
    (SIM + ["--control-period", "0.0015"], "control"), (SIM + ["--control-period", ""], "--control-period"),
    (SIM + ["--delay", "1"], "delay"), (SIM + ["--control-period", "0.005", "--delay", "-1"], "delay"),
    (SIM + ["--control-period", "0.005", "--delay", "1.5"], "--delay"),
    (SIM + ["--control-period", "0.005", "--delay", "1e3"], "--delay"),
    (SIM + ["--control-period", "0.005", "--delay", "99999999999999999999999"], "delay"),
    (SIM + ["--control-period", "0.005", "--delay", ""], "--delay"),
    (SIM + ["--saturation", "smooth"], "smooth"), (SIM + ["--saturation", "Hard"], "--saturation"),
    (SIM + ["--saturation", ""], "--saturation"), (SIM + ["--anti-windup", "off"], "--anti-windup"),
    # ---- simulate: other flags
    (SIM + ["--record-every", "0"], "--record-every"), (SIM + ["--record-every", "-1"], "--record-every"),
    (SIM + ["--record-every", "x"], "--record-every"), (SIM + ["--record-every", str(10 ** 30)], "--record-every"),
    (SIM + ["--gamma", "eq52"], "--gamma"), (SIM + ["--gamma", ""], "--gamma"),
    (SIM + ["--trajectory", ""], "trajectory"), (SIM + ["--trajectory", "circle "], "trajectory"),
    (SIM + ["--trajectory", "círculo"], "trajectory"), (SIM + ["--trajectory", "CIRCLE"], "trajectory"),
    (SIM + ["--controller", ""], "controller"), (SIM + ["--controller", "PID"], "controller"),
    (SIM + ["--controller", "ärc"], "controller"),
    # ---- --set
    (SIM + ["--set", "k_a"], "NAME=VALUE"), (SIM + ["--set", "=1"], "--set"), (SIM + ["--set", "k_a="], "k_a"),
    (SIM + ["--set", "k_a=nan"], "k_a"), (SIM + ["--set", "k_a=inf"], "k_a"), (SIM + ["--set", "k_a=-inf"], "k_a"),
    (SIM + ["--set", "k_a=1e309"], "k_a"), (SIM + ["--set", "k_a=-0"], "k_a"), (SIM + ["--set", "k_a=x"], "k_a"),
    (SIM + ["--set", "k_a=1=2"], "k_a"), (SIM + ["--set", "nosuch=1"], "nosuch"), (SIM + ["--set", "α=1"], "α"),
    (SIM + ["--set", " =1"], "--set"), (SIM + ["--set", "k_a=0x10"], "k_a"), (SIM + ["--set", ""], "--set"),
    (SIM + ["--set", "t_s=-1"], "t_s"), (SIM + ["--set", "t_s=1e9"], "t_s"), (SIM + ["--set", "U_max=0"], "U_max"),
    (SIM + ["--set", "U_max=-1"], "U_max"), (SIM + ["--set", "U_max=nan"], "U_max"),
    (SIM + ["--set", "noise_seed=-1"], "noise_seed"), (SIM + ["--set", "noise_seed=1.5"], "noise_seed"),
    (SIM + ["--set", "noise_seed=1e30"], "noise_seed"), (SIM + ["--set", "noise_q=-1"], "noise_q"),
    (SIM + ["--set", "m=" + "9" * 400], "m"),
    # ---- gains files
    (SIM + ["--gains", "MISSING"], "gains"), (SIM + ["--gains", "a\x00b"], "NUL"), (SIM + ["--gains", "DIR"], "gains"), (SIM + ["--gains", ""], "gains"),
    *[(SIM + ["--gains", f"GAINS:{name}"], "gains") for name in GAINS if name != "good"],
    (SIM + ["--gains", "GAINS:good", "--controller", "pid"], "controller"),
    # ---- output paths
    (SIM + ["--out", "FILE"], "FILE"), (SIM + ["--out", "FILE/sub"], "out"), (SIM + ["--out", ""], "--out"),
    (SIM + ["--out", "/proc/ukjax-test"], "/proc/ukjax-test"), (SIM + ["--out", "DANGLING"], "out"),
    (SIM + ["--out", "LINK_TO_FILE"], "out"), (SIM + ["--out", "LOOP"], "out"),
    (SIM + ["--out", "x" * 300], "x"), (SIM + ["--out", "a\x00b"], "NUL"), (SIM + ["--out", "FOREIGN"], "FOREIGN"),
    # ---- unknown, missing, repeated-in-conflict flags
    (SIM + ["--nosuch"], "--nosuch"), (SIM + ["-x"], "-x"), (SIM + ["extra"], "extra"),
    (["simulate", "--T", "0.1"], "--out"), (SIM + ["--T"], "--T"), (SIM + ["--set"], "--set"),
    (SIM + ["--overwrite=yes"], "--overwrite"), (SIM + ["--x32=1"], "--x32"),
    ([], "COMMAND"), (["simulat"], "simulat"), ([""], "''"), (["--nosuch"], "COMMAND"), (["SIMULATE"], "SIMULATE"),
    # ---- sweep: the spec
    (["sweep", "a\x00b"], "NUL"), (["sweep", "MISSING"], "spec"), (["sweep", "DIR"], "spec"), (["sweep", ""], "spec"), (["sweep", "FILE"], "spec"),
    *[(["sweep", f"SPEC:{name}"], SPEC_WORDS[name]) for name in SPECS if name != "good"],
    # ---- sweep: flags
    (["sweep", "SPEC:good", "--chunk", "0"], "--chunk"), (["sweep", "SPEC:good", "--chunk", "-1"], "--chunk"),
    (["sweep", "SPEC:good", "--chunk", "x"], "--chunk"), (["sweep", "SPEC:good", "--chunk", str(10 ** 30)], "--chunk"),
    (["sweep", "SPEC:good", "--devices", "0"], "--devices"), (["sweep", "SPEC:good", "--devices", "x"], "--devices"),
    (["sweep", "SPEC:good", "--devices", str(10 ** 30)], "--devices"),
    (["sweep", "SPEC:good", "--control-period", "nan"], "--control-period"),
    (["sweep", "SPEC:good", "--control-period", "1e9"], "control"),
    (["sweep", "SPEC:good", "--delay", "-1"], "delay"), (["sweep", "SPEC:good", "--saturation", "smooth"], "smooth"),
    (["sweep", "SPEC:good", "--resume", "--overwrite"], "--overwrite"),
    (["sweep", "SPEC:good", "--num-processes", "2"], "--distributed"),
    (["sweep", "SPEC:good", "--distributed", "--coordinator", "host"], "--coordinator"),
    (["sweep", "SPEC:good", "--distributed", "--coordinator", "host:0"], "--coordinator"),
    (["sweep", "SPEC:good", "--distributed", "--coordinator", "host:99999"], "--coordinator"),
    (["sweep", "SPEC:good", "--distributed", "--init-timeout", "inf"], "--init-timeout"),
    (["sweep", "SPEC:good", "--distributed", "--init-timeout", "nan"], "--init-timeout"),
    (["sweep", "SPEC:good", "--distributed", "--init-timeout", "0"], "--init-timeout"),
    (["sweep", "SPEC:good", "--distributed", "--init-timeout", "-1"], "--init-timeout"),
    (["sweep", "SPEC:good", "--distributed", "--num-processes", "0"], "--num-processes"),
    (["sweep", "SPEC:good", "--distributed", "--num-processes", "2", "--process-id", "2"], "--process-id"),
    (["sweep", "SPEC:good", "--distributed", "--process-id", "-1"], "--process-id"),
    (["sweep", "SPEC:good", "--out", "FILE"], "FILE"), (["sweep", "SPEC:good", "--out", "FOREIGN"], "FOREIGN"),
    (["sweep", "SPEC:good", "SPEC:good"], "unrecognized"),
    # ---- tune
    (TUNE + ["--steps", "-1"], "--steps"), (TUNE + ["--steps", "x"], "--steps"), (TUNE + ["--steps", "1e3"], "--steps"),
    (TUNE + ["--steps", str(10 ** 30)], "--steps"), (TUNE + ["--lr", "nan"], "--lr"), (TUNE + ["--lr", "inf"], "--lr"),
    (TUNE + ["--lr", "0"], "--lr"), (TUNE + ["--lr", "-0.1"], "--lr"), (TUNE + ["--lr", "1e309"], "--lr"),
    (TUNE + ["--method", "adam"], "--method"), (TUNE + ["--population", "1"], "--population"),
    (TUNE + ["--population", "0"], "--population"), (TUNE + ["--population", str(10 ** 30)], "--population"),
    (TUNE + ["--box", "1"], "--box"), (TUNE + ["--box", "0.5"], "--box"), (TUNE + ["--box", "nan"], "--box"),
    (TUNE + ["--box", "inf"], "--box"), (TUNE + ["--robust", "0"], "--robust"), (TUNE + ["--robust", "-1"], "--robust"),
    (TUNE + ["--robust", str(10 ** 30)], "robust"), (TUNE + ["--noise-seeds", "0"], "--noise-seeds"),
    (TUNE + ["--noise-seeds", "2"], "noise"), (TUNE + ["--worst", "min"], "--worst"), (TUNE + ["--grad", "both"], "--grad"),
    (TUNE + ["--seed", "-1"], "--seed"), (TUNE + ["--seed", str(2 ** 63)], "--seed"),
    (TUNE + ["--seed", str(2 ** 64)], "--seed"), (TUNE + ["--seed", "x"], "--seed"), (TUNE + ["--seed", "1.5"], "--seed"),
    (TUNE + ["--params", "nosuch"], "nosuch"), (TUNE + ["--params", ""], "--params"), (TUNE + ["--params", ","], "--params"),
    (TUNE + ["--params", "k_a,k_a"], "k_a"), (TUNE + ["--params", "k_p"], "k_p"),
    (TUNE + ["--devices", "0"], "--devices"), (TUNE + ["--T", "nan"], "T"), (TUNE + ["--set", "k_a=nan"], "k_a"),
    (TUNE + ["--distributed", "--init-timeout", "1e300"], "--init-timeout"), (TUNE + ["--out", "FILE"], "FILE"),
    # ---- bounds
    (BOUNDS + ["--d-bar", "nan"], "d_bar"), (BOUNDS + ["--d-bar", "inf"], "d_bar"), (BOUNDS + ["--d-bar", "-1"], "d_bar"),
    (BOUNDS + ["--d-bar", "0"], "d_bar"), (BOUNDS + ["--d-bar", ""], "--d-bar"), (BOUNDS + ["--T", "nan"], "T"),
    (BOUNDS + ["--set", "nosuch=1"], "nosuch"), (BOUNDS + ["--gains", "MISSING"], "gains"),
    (BOUNDS + ["--trajectory", "triangle"], "trajectory"), (BOUNDS + ["--controller", "pid"], "--controller"),
    (BOUNDS + ["--out", "x"], "--out"),
    # ---- compare
    (["compare", "MISSING", "RUN_B", "--out", "OUT"], "missing"), (["compare", "FILE", "RUN_B", "--out", "OUT"], "FILE"),
    (["compare", "DIR", "RUN_B", "--out", "OUT"], "DIR"),
    (["compare", "RUN_A", "RUN_B", "--labels", "a", "--out", "OUT"], "--labels"),
    (["compare", "RUN_A", "RUN_B", "--labels", "a,b,c", "--out", "OUT"], "--labels"),
    (["compare", "RUN_A", "RUN_B", "--labels", "", "--out", "OUT"], "--labels"),
    (["compare", "RUN_A", "RUN_B", "--labels", "a,", "--out", "OUT"], "--labels"),
    (["compare", "RUN_A", "RUN_B", "--labels", "a,a", "--out", "OUT"], "--labels"),
    (["compare", "RUN_A", "RUN_B", "--out", "RUN_A"], "input folder"),
    (["compare", "RUN_A", "RUN_B", "--out", "FILE"], "FILE"), (["compare", "RUN_A", "RUN_B", "--out", "FOREIGN"], "FOREIGN"),
    (["compare", "--out", "OUT"], "DIR"), (["compare", "RUN_A", "RUN_B"], "--out"),
    # ---- reproduce, params, bench
    (["reproduce", "--T", "nan", "--out", "OUT"], "T"), (["reproduce", "--T", "inf", "--out", "OUT"], "T"),
    (["reproduce", "--T", "1", "--out", "OUT"], "t_s"), (["reproduce", "--dt", "0", "--out", "OUT"], "dt"),
    (["reproduce", "--T", "1e309", "--out", "OUT"], "T"), (["reproduce", "--out", "FILE"], "FILE"),
    (["reproduce", "--out", "FOREIGN"], "FOREIGN"), (["reproduce", "--nosuch", "--out", "OUT"], "--nosuch"),
    (["reproduce"], "--out"),
    (["params", "--nosuch"], "--nosuch"), (["params", "extra"], "extra"), (["params", "--json=1"], "--json"),
    (["bench", "--nosuch", "--out", "OUT"], "--nosuch"), (["bench"], "--out"),
]


def _needs_out(argv):
    return argv[:1] and argv[0] in ("simulate", "sweep", "tune") and "--out" not in argv and len(argv) > 1 \
        and not (argv[0] == "simulate" and argv[1:] == ["--T", "0.1"])


def _tree(folder):
    out = {}
    for root, dirs, names in os.walk(folder):
        for n in dirs + names:
            p = os.path.join(root, n)
            st = os.lstat(p)
            out[os.path.relpath(p, folder)] = (st.st_mode, st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two simulate folders for compare's cases."""
    base = tmp_path_factory.mktemp("adv_runs")
    for name, extra in (("a", []), ("b", ["--controller", "pid"])):
        assert main([*SIM, "--record-every", "5", *extra, "--out", str(base / name)]) == 0
    return base / "a", base / "b"


def _place(tmp, runs):
    """The named things of the cases, made in the (empty) working folder tmp."""
    (tmp / "FILE").write_text("a file\n")
    (tmp / "DIR").mkdir()
    (tmp / "FOREIGN").mkdir()
    (tmp / "FOREIGN" / "thesis.tex").write_text("mine\n")
    os.symlink(tmp / "nowhere", tmp / "DANGLING")
    os.symlink(tmp / "FILE", tmp / "LINK_TO_FILE")
    os.symlink(tmp / "LOOP", tmp / "LOOP")
    names = {"FILE": "FILE", "DIR": "DIR", "FOREIGN": "FOREIGN", "DANGLING": "DANGLING", "LINK_TO_FILE": "LINK_TO_FILE",
             "LOOP": "LOOP", "MISSING": "missing", "OUT": "out", "RUN_A": str(runs[0]), "RUN_B": str(runs[1])}
    for name, text in SPECS.items():
        (tmp / f"spec_{name}.toml").write_text(text)
        names[f"SPEC:{name}"] = f"spec_{name}.toml"
    for name, text in GAINS.items():
        (tmp / f"gains_{name}.json").write_bytes(text if isinstance(text, bytes) else text.encode())
        names[f"GAINS:{name}"] = f"gains_{name}.json"
    return names


def _id(case):
    argv, _ = case
    return " ".join(a if a else "''" for a in argv)[:80]


def test_the_set_is_large_enough():
    assert len(CASES) >= 150
    assert len({tuple(a) for a, _ in CASES}) == len(CASES)  # no case twice


@pytest.mark.parametrize("case", CASES, ids=[_id(c) for c in CASES])
def test_refused_in_one_line(case, runs, tmp_path, monkeypatch, capsys):
    argv, word = case
    monkeypatch.chdir(tmp_path)
    names = _place(tmp_path, runs)
    argv = [names.get(a, a) for a in argv]
    if _needs_out(argv):
        argv += ["--out", "out"]
    before = _tree(tmp_path)
    runs_before = [_tree(r) for r in runs]
    code = main(argv)
    cap = capsys.readouterr()
    lines = cap.err.splitlines()
    assert code == 2, (code, cap.err)
    assert len(lines) == 1 and "Traceback" not in cap.err, cap.err
    assert lines[0].startswith("ukjax") and "error:" in lines[0], lines[0]
    assert word in lines[0], (word, lines[0])
    assert cap.out == "", cap.out
    assert _tree(tmp_path) == before  # nothing written, nothing removed
    assert [_tree(r) for r in runs] == runs_before
