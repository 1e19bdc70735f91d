"""Issue 35, items 3, 5 and part of 2 and 4, at the command line: compare like every other command
(the folder lock, a run marker, no input folder as output, distinct labels), the environment
(a bad XLA_FLAGS before --out is touched; matplotlib's cache warnings kept off stderr), the
temporary chunk files an interrupted sweep leaves, and a spec's seeds in 0..2^63-1.

The contract checked everywhere: exit 2, exactly one line on stderr naming the problem (no
traceback), and nothing of the user's touched (each folder listed, with sizes and times, before
and after)."""
import csv
import json
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ukjax import cli
from ukjax import sweep as core
from ukjax.app import compare as app_compare
from ukjax.app import files
from ukjax.app import sweep as app_sweep
from ukjax.cli import main
from test_reliability import _main, _one_error_line  # the same in-process CLI helpers

FAST = ["--T", "0.1", "--set", "t_s=0.05", "--record-every", "5"]


def _tree(folder):
    """Every entry under ``folder`` with its kind, size and modification time (what 'touched' means),
    but ukjax's lock file (.ukjax.lock: taken, and rewritten with the holder's pid, before a folder's
    run is checked; it holds nothing of the user's)."""
    out = {}
    for root, dirs, names in os.walk(folder):
        for n in dirs + names:
            if n == files.LOCK_NAME and root == str(folder):
                continue
            p = os.path.join(root, n)
            st = os.lstat(p)
            out[os.path.relpath(p, folder)] = (st.st_mode, st.st_size, st.st_mtime_ns)
    return out


def _env():
    env = dict(os.environ)
    env.pop("MPLCONFIGDIR", None)
    return env


# ---------------------------------------------------------------- compare (item 3)

@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("cmp_runs")
    for name, extra in (("arc", []), ("pid", ["--controller", "pid"])):
        assert main(["simulate", *FAST, *extra, "--out", str(base / name)]) == 0
    return base / "arc", base / "pid"


def test_compare_holds_its_folder_with_a_marker_and_writes_its_known_outputs(runs, tmp_path, capsys):
    a, b = runs
    out = tmp_path / "cmp"
    code, stdout, err = _main(["compare", str(a), str(b), "--out", str(out)], capsys)
    assert code == 0 and err == "", err
    names = sorted(os.listdir(out))
    assert names == sorted([files.LOCK_NAME, files.MARK_NAME, *files.KNOWN_OUTPUTS["compare"]])
    marker = json.loads((out / files.MARK_NAME).read_text())
    assert marker["command"] == "compare" and marker["complete"] is True
    assert marker["files"] == sorted(files.KNOWN_OUTPUTS["compare"])
    assert files.owned_files(str(out)) == sorted(files.KNOWN_OUTPUTS["compare"])
    # the same comparison again goes on (its own files replaced); other labels are another run
    code, _, err = _main(["compare", str(a), str(b), "--out", str(out)], capsys)
    assert code == 0, err
    before = _tree(out)
    code, _, err = _main(["compare", str(a), str(b), "--labels", "x,y", "--out", str(out)], capsys)
    assert code == 2
    line = _one_error_line(err, "holds a `ukjax compare` run", "use another --out")
    assert "--overwrite" not in line  # compare has no --overwrite: not offered
    assert _tree(out) == before
    assert [r["run"] for r in csv.DictReader(open(out / "compare.csv"))] == ["arc", "pid"]


def test_compare_refuses_a_folder_held_by_another_run(runs, tmp_path, capsys):
    a, b = runs
    out = tmp_path / "held"
    with files.locked_output(str(out), "sweep", "fp"):  # a second flock, even in this process, waits
        before = _tree(out)
        code, _, err = _main(["compare", str(a), str(b), "--out", str(out)], capsys)
        assert code == 2
        _one_error_line(err, "is in use by", "ukjax sweep")
        assert _tree(out) == before
        assert "compare.png" not in os.listdir(out)


def test_compare_refuses_a_folder_holding_another_run_or_foreign_files(runs, tmp_path, capsys):
    a, b = runs
    other = tmp_path / "other_sim"
    shutil.copytree(a, other)  # a simulate folder that is not an input
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("mine")
    (foreign / ".notes.tmp.txt").write_text("mine too")
    for out, words in ((other, ["holds the outputs of `ukjax simulate`"]),
                       (foreign, ["is not empty", "holds no ukjax run"])):
        before = _tree(out)
        code, _, err = _main(["compare", str(a), str(b), "--out", str(out)], capsys)
        assert code == 2
        line = _one_error_line(err, *words)
        assert "--overwrite" not in line
        assert _tree(out) == before, out


@pytest.mark.parametrize("which", ["same", "inside", "dotted"])
def test_compare_refuses_an_input_folder_as_output(runs, tmp_path, capsys, which):
    a, b = runs
    out = {"same": str(a), "inside": str(a / "cmp"), "dotted": str(a / ".." / b.name / ".")}[which]
    before_a, before_b = _tree(a), _tree(b)
    code, _, err = _main(["compare", str(a), str(b), "--out", out], capsys)
    assert code == 2
    _one_error_line(err, "input folder")
    assert _tree(a) == before_a and _tree(b) == before_b


@pytest.mark.parametrize("labels", ["x,x", "A, A", "p,q,p"])
def test_compare_refuses_duplicate_labels(runs, tmp_path, capsys, labels):
    a, b = runs
    folders = [str(a), str(b), str(a)][:len(labels.split(","))]
    out = tmp_path / "never"
    code, _, err = _main(["compare", *folders, "--labels", labels, "--out", str(out)], capsys)
    assert code == 2
    _one_error_line(err, "--labels must be distinct")
    assert not out.exists()


def test_compare_outputs_appear_whole(runs, tmp_path, capsys, monkeypatch):
    """A failure after compare.png is written leaves no compare file and no staging folder."""
    a, b = runs
    out = tmp_path / "cmp"

    def fail(runs_):
        raise OSError("cannot write 'compare.csv': No space left on device")
    monkeypatch.setattr(app_compare, "compare_csv", fail)
    code, _, err = _main(["compare", str(a), str(b), "--out", str(out)], capsys)
    assert code == 2
    _one_error_line(err, "No space left")
    assert not out.exists()  # the folder the run created goes again: no marker, no lock, no staging
    # a folder that holds the same comparison keeps it whole (its marker says the rerun did not finish)
    monkeypatch.undo()
    assert main(["compare", str(a), str(b), "--out", str(out)]) == 0
    before = {n: (out / n).read_bytes() for n in files.KNOWN_OUTPUTS["compare"]}
    monkeypatch.setattr(app_compare, "compare_csv", fail)
    code, _, err = _main(["compare", str(a), str(b), "--out", str(out)], capsys)
    assert code == 2
    assert {n: (out / n).read_bytes() for n in files.KNOWN_OUTPUTS["compare"]} == before
    assert not [n for n in os.listdir(out) if n.startswith(".ukjax-staging-")]
    assert json.loads((out / files.MARK_NAME).read_text())["complete"] is False


def test_compare_help_names_the_figure_it_writes(capsys):
    assert main(["compare", "--help"]) == 0
    text = capsys.readouterr().out
    assert "compare_*.png" not in text and "compare.png" in text


# ---------------------------------------------------------------- the environment (item 5)

BAD_XLA = ["--xla_this_flag_does_not_exist=1", "--xla_force_host_platform_device_count=abc", "garbage"]


@pytest.mark.parametrize("flags", BAD_XLA)
def test_a_bad_xla_flags_fails_in_one_line_before_the_folder_is_touched(tmp_path, flags):
    new, mine = tmp_path / "new", tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("mine")
    (mine / ".draft.tmpl").write_text("mine")
    for out in (new, mine):
        before = _tree(mine)
        p = subprocess.run([sys.executable, "-m", "ukjax.cli", "simulate", "--T", "0.05", "--set", "t_s=0.01",
                            "--out", str(out)], env=dict(_env(), XLA_FLAGS=flags), capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 2, p.stderr
        line = _one_error_line(p.stderr, "ukjax simulate: error: XLA_FLAGS", "fix or unset XLA_FLAGS")
        assert flags.split("=")[0].lstrip("-") in line or "Could not open file" in line, line
        assert p.stdout == ""
        assert not new.exists()
        assert _tree(mine) == before  # no lock, no marker, no staging folder


def test_xla_flags_check_passes_good_flags_and_is_asked_once(monkeypatch):
    assert cli._probe_xla_flags("--xla_cpu_enable_fast_math=false", _env()) is None
    assert "Unknown flag" in cli._probe_xla_flags("--xla_this_flag_does_not_exist=1", _env())
    asked = []
    monkeypatch.setattr(cli, "_probe_xla_flags", lambda flags, env: asked.append(flags) or "bad")
    monkeypatch.setattr(cli, "_checked_flags", {})
    from ukjax import xla
    monkeypatch.setattr(xla, "_backends_started", lambda: False)
    # ukjax's own entries are not asked about
    cli._check_xla_flags({"XLA_FLAGS": f"{xla.FLAG} --xla_force_host_platform_device_count=2"})
    cli._check_xla_flags({})
    assert asked == []
    for _ in range(2):
        with pytest.raises(ValueError, match="XLA_FLAGS is refused by XLA: bad"):
            cli._check_xla_flags({"XLA_FLAGS": "--xla_whatever=1"})
    assert asked == ["--xla_whatever=1"]  # once per process
    # a process whose backend runs has had its flags accepted already
    monkeypatch.setattr(xla, "_backends_started", lambda: True)
    cli._check_xla_flags({"XLA_FLAGS": "--xla_other=1"})
    assert asked == ["--xla_whatever=1"]


def test_matplotlib_dirs_are_redirected_only_when_unwritable(tmp_path):
    from ukjax.app import plots
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    env = {"XDG_CACHE_HOME": str(a_file), "XDG_CONFIG_HOME": str(tmp_path / "config")}
    plots._quiet_matplotlib_dirs(env)
    d = env["MPLCONFIGDIR"]
    assert os.path.isdir(d) and os.access(d, os.W_OK) and not os.path.islink(d)
    assert not os.stat(d).st_mode & 0o022
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache"), "XDG_CONFIG_HOME": str(tmp_path / "config")}
    plots._quiet_matplotlib_dirs(env)
    assert "MPLCONFIGDIR" not in env  # writable: matplotlib's own folders, untouched
    env = {"MPLCONFIGDIR": str(a_file)}
    plots._quiet_matplotlib_dirs(env)
    assert env["MPLCONFIGDIR"] != str(a_file) and os.path.isdir(env["MPLCONFIGDIR"])


FIGURE = textwrap.dedent("""
    import sys
    from ukjax.app import files, plots
    fig, ax = plots.plt.subplots()
    ax.plot([0, 1], [0, 1])
    files.save_figure(fig, sys.argv[1])
""")


@pytest.mark.parametrize("case", ["xdg_cache_is_a_file", "home_is_a_file", "read_only_home"])
def test_matplotlib_prints_nothing_without_a_writable_cache(tmp_path, case):
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    env = _env()
    env.pop("XDG_CACHE_HOME", None)
    env.pop("XDG_CONFIG_HOME", None)
    if case == "xdg_cache_is_a_file":
        env["XDG_CACHE_HOME"] = str(a_file)
    elif case == "home_is_a_file":
        env["HOME"] = str(a_file)
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes into a read-only folder")
        home = tmp_path / "home"
        home.mkdir()
        home.chmod(0o555)
        env["HOME"] = str(home)
    p = subprocess.run([sys.executable, "-c", FIGURE, str(tmp_path / "f.png")], env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    assert (tmp_path / "f.png").stat().st_size > 1000


# ---------------------------------------------------------------- chunk temp files (item 4, part)

SPEC = textwrap.dedent("""
    [sweep]
    T = 0.2
    dt = 1e-3
    [fixed]
    t_s = 0.1
    [grid]
    k_a = [1.0, 2.0]
    k_b = [0.1, 0.2]
""")
#: temporary files of ukjax's exact form for a chunks/ folder's own names (removed on resume)
OURS = [".chunk_000001.npz.deadbeef.tmp.npz", ".chunk_000003.npz.0123abcd.tmp.npz", ".state.json.89abcdef.tmp"]
#: near misses: not of that form, or not a chunk name (kept)
NOT_OURS = [".chunk_000001.npz.tmp", ".chunk_000001.npz.DEADBEEF.tmp.npz", ".chunk_mine.npz.deadbeef.tmp.npz",
            ".notes.txt.deadbeef.tmp", "chunk_000001.npz.deadbeef.tmp.npz", ".chunk_000001.npz.deadbee.tmp.npz",
            "notes.txt"]


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    d = tmp_path_factory.mktemp("swept35")
    spec = d / "spec.toml"
    spec.write_text(SPEC)
    out = d / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--chunk", "1", "--devices", "1", "--no-progress"]) == 0
    return spec, out, dict(np.load(out / "results.npz"))


def _plant(chunks, names, data=b"x" * 64):
    for n in names:
        (chunks / n).write_bytes(data)


def test_resume_removes_our_temporary_chunk_files_and_only_those(swept, tmp_path, capsys):
    spec, out, ref = swept
    d = tmp_path / "d"
    shutil.copytree(out, d)
    chunks = d / "chunks"
    os.remove(chunks / "chunk_000003.npz")  # interrupted between a chunk's write and its rename
    for n in ("results.npz", "results.csv", "meta.json"):
        os.remove(d / n)
    _plant(chunks, OURS + NOT_OURS)
    (chunks / ".chunk_000002.npz.feedface.tmp.npz").mkdir()  # a folder of that name: not a file of ours
    os.symlink(tmp_path / "elsewhere", chunks / ".chunk_000000.npz.cafebabe.tmp.npz")
    code, _, err = _main(["sweep", str(spec), "--out", str(d), "--resume", "--chunk", "1", "--devices", "1",
                          "--no-progress"], capsys)
    assert code == 0, err
    assert "3 of 4 chunks already done" in err
    left = set(os.listdir(chunks))
    assert not left & set(OURS), left
    assert set(NOT_OURS) | {".chunk_000002.npz.feedface.tmp.npz", ".chunk_000000.npz.cafebabe.tmp.npz"} <= left
    for k in ref:
        if k != "axes":
            np.testing.assert_array_equal(ref[k], np.load(d / "results.npz")[k], err_msg=k)


def test_temporary_chunk_files_stay_in_a_folder_of_another_run(swept, tmp_path, capsys):
    spec, out, _ = swept
    d = tmp_path / "d"
    shutil.copytree(out, d)
    _plant(d / "chunks", OURS)
    other = tmp_path / "other.toml"
    other.write_text(SPEC.replace("k_b = [0.1, 0.2]", "k_b = [0.1, 0.3]"))
    before = _tree(d)
    for extra in ([], ["--resume"]):
        code, _, err = _main(["sweep", str(other), "--out", str(d), *extra, "--no-progress"], capsys)
        assert code == 2
        _one_error_line(err, "different spec")
        assert _tree(d) == before
    # a folder without ukjax's marker is no sweep of ours: nothing there is removed
    os.remove(d / files.MARK_NAME)
    before = _tree(d)
    code, _, err = _main(["sweep", str(spec), "--out", str(d), "--resume", "--no-progress"], capsys)
    assert code == 2
    _one_error_line(err)
    assert _tree(d) == before


def test_remove_chunk_temps_keeps_everything_but_our_exact_forms(tmp_path):
    chunks = tmp_path / "chunks"
    chunks.mkdir()
    _plant(chunks, OURS + NOT_OURS)
    files._remove_chunk_temps(str(chunks))
    assert sorted(os.listdir(chunks)) == sorted(NOT_OURS)
    link = tmp_path / "link"
    os.symlink(chunks, link)
    _plant(chunks, OURS)
    files._remove_chunk_temps(str(link))  # a chunks/ that is a link is not followed
    assert set(OURS) <= set(os.listdir(chunks))


# ---------------------------------------------------------------- seeds (item 2, part)

RANDOM = textwrap.dedent("""
    [sweep]
    T = 0.05
    dt = 1e-3
    [fixed]
    t_s = 0.01
    [random]
    n = 2
    seed = SEED
    k_a = {uniform = [1.0, 2.0]}
""")


@pytest.mark.parametrize("seed", [str(2 ** 63), str(2 ** 64), "99999999999999999999999", "-1"])
def test_a_random_seed_outside_0_to_2_63_is_one_line(tmp_path, capsys, seed):
    spec = tmp_path / "spec.toml"
    spec.write_text(RANDOM.replace("SEED", seed))
    out = tmp_path / "out"
    code, _, err = _main(["sweep", str(spec), "--out", str(out), "--no-progress"], capsys)
    assert code == 2
    _one_error_line(err, "[random] seed", "0..2^63-1")
    assert not out.exists()


@pytest.mark.parametrize("seed", [0, 2 ** 63 - 1])
def test_random_seeds_at_the_ends_of_the_range_are_taken(seed):
    import tomllib
    spec = core.parse_spec(tomllib.loads(RANDOM.replace("SEED", str(seed))))
    assert spec.random["seed"] == seed
    assert app_sweep is not None


NOISE = textwrap.dedent("""
    [sweep]
    T = 0.05
    dt = 1e-3
    [fixed]
    t_s = 0.01
    noise_q = 1e-4
    FIXED
    [grid]
    k_a = [1.0, 2.0]
    GRID
""")


@pytest.mark.parametrize("where,value", [("fixed", str(2 ** 32)), ("fixed", str(2 ** 63)), ("fixed", "-1"),
                                         ("grid", f"[0, {2 ** 64}]"), ("fixed", "1.5")])
def test_a_noise_seed_outside_its_range_is_one_line(tmp_path, capsys, where, value):
    line = f"noise_seed = {value}"
    text = NOISE.replace("FIXED", line if where == "fixed" else "").replace("GRID", line if where == "grid" else "")
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    out = tmp_path / "out"
    code, _, err = _main(["sweep", str(spec), "--out", str(out), "--no-progress"], capsys)
    assert code == 2, err
    _one_error_line(err, "noise_seed")
    assert not out.exists()
