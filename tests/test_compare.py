"""`ukjax compare`: two simulate runs (and a tune folder) overlaid; compare.md / compare.csv hold
every metric per run and the settings that differ; bad input is one line, nothing written."""
import csv
import json

import pytest

from ukjax.cli import main


def _main(argv, capsys):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("runs")
    for name, extra in (("arc_run", []), ("pid_run", ["--controller", "pid"])):
        assert main(["simulate", "--T", "0.5", "--set", "t_s=0.2", "--record-every", "5", *extra,
                     "--out", str(base / name)]) == 0
    return base / "arc_run", base / "pid_run"


def test_compare_two_simulate_runs(two_runs, tmp_path, capsys):
    a, b = two_runs
    out = tmp_path / "cmp"
    code, stdout, err = _main(["compare", str(a), str(b), "--out", str(out)], capsys)
    assert code == 0, err
    assert (out / "compare.png").stat().st_size > 10000
    rows = list(csv.DictReader(open(out / "compare.csv")))
    assert [r["run"] for r in rows] == ["arc_run", "pid_run"]  # labels default to the folder names
    ma = json.loads((a / "metrics.json").read_text())
    for k, v in ma.items():  # every metric of the run
        if k != "config":
            assert k in rows[0], k
    assert float(rows[0]["objective"]) == pytest.approx(ma["objective"], rel=1e-12)
    assert rows[0]["controller"] == "arc" and rows[1]["controller"] == "pid"  # a setting that differs
    assert "m" not in rows[0]  # one that does not
    # a gain only one controller reads is that run's alone: empty under the other, not its default
    assert float(rows[0]["k_c"]) == 8.0 and rows[1]["k_c"] == ""
    assert float(rows[1]["Kp"]) > 0 and rows[0]["Kp"] == ""
    md = (out / "compare.md").read_text()
    assert "| metric | arc_run | pid_run |" in md and "| controller | arc | pid |" in md
    assert "compare.png" in md


def test_compare_labels_and_errors(two_runs, tmp_path, capsys):
    a, b = two_runs
    out = tmp_path / "cmp"
    code, _, err = _main(["compare", str(a), str(b), "--labels", "ARC,PID", "--out", str(out)], capsys)
    assert code == 0, err
    assert [r["run"] for r in csv.DictReader(open(out / "compare.csv"))] == ["ARC", "PID"]
    for argv, msg in ((["--labels", "only_one"], "--labels needs 2"),):
        code, _, err = _main(["compare", str(a), str(b), *argv, "--out", str(tmp_path / "never")], capsys)
        assert code == 2 and msg in err and len(err.strip().splitlines()) == 1, err
    code, _, err = _main(["compare", str(a), str(tmp_path / "missing"), "--out", str(tmp_path / "never")], capsys)
    assert code == 2 and "is not a folder" in err and len(err.strip().splitlines()) == 1
    code, _, err = _main(["compare", str(a), str(tmp_path), "--out", str(tmp_path / "never")], capsys)
    assert code == 2 and "neither a simulate run" in err
    assert not (tmp_path / "never").exists()


def test_compare_tune_folder_before_and_after(two_runs, tmp_path, capsys):
    """A tune folder is two runs, simulated from gains.json (after) and run.json's start (before):
    their J is the tuner's nominal J before and after."""
    tune = tmp_path / "tuned"
    code, _, err = _main(["tune", "--T", "0.3", "--set", "t_s=0.1", "--steps", "1", "--out", str(tune)], capsys)
    assert code == 0, err
    summary = json.loads((tune / "summary.json").read_text())
    out = tmp_path / "cmp"
    code, _, err = _main(["compare", str(tune), str(two_runs[0]), "--out", str(out)], capsys)
    assert code == 0, err
    rows = {r["run"]: r for r in csv.DictReader(open(out / "compare.csv"))}
    assert set(rows) == {"tuned before", "tuned after", "arc_run"}
    for tag in ("before", "after"):
        assert float(rows[f"tuned {tag}"]["objective"]) == pytest.approx(
            summary[tag]["nominal"]["objective"], rel=1e-9)
    assert "T" in rows["arc_run"]  # 0.3 s against 0.5 s: a setting that differs
    # tune's own compare.csv (from the rollouts it ran, app/compare's tables) agrees with the
    # re-simulated before/after above and with summary.json; the tuned gain is a differing setting
    own = {r["run"]: r for r in csv.DictReader(open(tune / "compare.csv"))}
    assert set(own) == {"before", "after"}
    for tag in ("before", "after"):
        assert float(own[tag]["objective"]) == pytest.approx(float(rows[f"tuned {tag}"]["objective"]), rel=1e-9)
        assert float(own[tag]["objective_held_out"]) == pytest.approx(summary[tag]["held_out"]["objective"],
                                                                       rel=1e-12)
    run = json.loads((tune / "run.json").read_text())
    for name in run["tuned"]:
        if float(own["before"][name]) != float(own["after"][name]):
            assert float(own["before"][name]) == pytest.approx(run["start"][name], rel=1e-12)
    md = (tune / "compare.md").read_text()
    assert "| metric | before | after |" in md and "![comparison](compare.png)" in md
    assert (tune / "compare.png").stat().st_size > 10000
