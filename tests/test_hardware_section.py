"""`ukjax reproduce`'s section "On hardware limits" (ukjax/app/hardware.py): the table's voltage
activity and flags, the records at every held sample, fig_hw_voltages.png's one row of panels
per controller. One short run of the section (T = 2.5 s, the shortest past t_s = 2 s) serves all."""
import json
import math

import numpy as np
import pytest

from ukjax.app import files, hardware, plots

T = 2.5
NEW = {"U_tv": "U_tv [V/s]", "U_rms": "U_rms [V]", "chattering": "chattering", "lost": "lost"}


@pytest.fixture(scope="module")
def res():
    return hardware.runs(T)


@pytest.fixture
def written(res, tmp_path, monkeypatch):
    """hardware.write on the fixture's runs: (markdown, out folder, the voltage figure)."""
    figs = []
    monkeypatch.setattr(hardware, "runs", lambda T_, progress=None: res)
    save = files.save_figure
    monkeypatch.setattr(files, "save_figure", lambda fig, path: (figs.append(fig), save(fig, path))[1])
    md = hardware.write(str(tmp_path), T=T)
    assert len(figs) == 1
    yield md, tmp_path, figs[0]
    plots.close(figs[0])


def _table(md):
    rows = [ln for ln in md.splitlines() if ln.startswith("| ")]
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in rows]
    return cells[0], cells[1:]


def test_table_reports_voltage_activity_and_flags(res, written):
    md, out, _ = written
    head, body = _table(md)
    for label in NEW.values():
        assert label in head, label
    assert [label for _, label in hardware.ROWS] == head[3:]
    assert len(body) == len(res)
    where = {"continuous, no limit": 0.0, **{f"Tc = {Tc * 1e3:g} ms, 24 V": Tc for Tc in hardware.PERIODS}}
    seen = set()
    for row in body:
        key = (where[row[0]], row[1].lower(), row[2])
        seen.add(key)
        m = res[key].metrics
        for name, label in NEW.items():
            cell = row[head.index(label)]
            if isinstance(m[name], bool):
                assert cell == str(m[name]), (key, name)
            else:
                assert cell == hardware._fmt(m[name]), (key, name, cell, m[name])
                assert math.isclose(float(cell), m[name], rel_tol=5e-3), (key, name, cell, m[name])  # 3 digits at least
    assert seen == set(res)
    saved = json.loads((out / "hardware.json").read_text())  # hardware.json carries them too
    for (Tc, c, kind), r in res.items():
        assert {k: saved[f"Tc={Tc:g} {c} {kind}"][k] for k in NEW} == {k: r.metrics[k] for k in NEW}
    text = md.split("| control")[0]
    assert "U_tv" in text and "chattering" in text and "rounding" in text and "lost" in text


def test_sampled_runs_record_every_held_sample(res):
    for (Tc, c, kind), r in res.items():
        dt = np.diff(np.asarray(r.record["t"]))
        np.testing.assert_allclose(dt, Tc if Tc else 10e-3, rtol=1e-9, err_msg=str((Tc, c, kind)))


def _drawn(ax):
    return [ln for ln in ax.lines if len(ln.get_xdata()) > 2]


def _limits(ax):
    return sorted(float(ln.get_ydata()[0]) for ln in ax.lines
                  if len(ln.get_ydata()) == 2 and np.ptp(np.asarray(ln.get_ydata(), float)) == 0)


def test_voltage_figure_has_a_row_of_panels_per_controller(res, written):
    _, out, fig = written
    assert (out / "fig_hw_voltages.png").stat().st_size > 0
    recs, mets, panels = hardware.figure_runs(res)
    assert set(panels) == {"ARC", "PID"}
    with_data = [ax for ax in fig.axes if _drawn(ax)]
    assert len(with_data) == 4  # the whole run and the zoom, per controller
    title = fig.get_suptitle()
    assert f"{hardware.U_MAX:g} V" in title and f"Tc = {hardware.PERIODS[-1] * 1e3:g} ms" in title
    assert f"delay {hardware.DELAY}" in title
    Tc = hardware.PERIODS[-1]
    for ax in with_data:
        panel = ax.get_title().split(":")[0]
        names = [ln.get_label().split(":")[0] for ln in _drawn(ax)]
        assert names == panels[panel]  # each controller's runs in its own panels, and only those
        assert _limits(ax) == [-hardware.U_MAX, hardware.U_MAX]
        for ln in _drawn(ax):
            name, label = ln.get_label().split(":")[0], ln.get_label()
            assert ("chattering" in label) == mets[name]["chattering"], label
            assert ("lost" in label) == mets[name]["lost"], label
            t, rec = np.asarray(ln.get_xdata()), recs[name]
            np.testing.assert_allclose(np.diff(t), Tc, rtol=1e-9)  # every hold
            i = np.searchsorted(np.asarray(rec["t"]), t[0])
            np.testing.assert_array_equal(ln.get_ydata(), np.asarray(rec["U"])[i:i + len(t), 0])
    zooms = [ax for ax in with_data if "zoom" in ax.get_title()]
    assert len(zooms) == 2 and all(np.ptp(_drawn(ax)[0].get_xdata()) < T / 2 for ax in zooms)


def test_voltage_figure_labels_flags_without_a_run():
    """The figure function alone: flags from the metrics given, one row per panel, one row by default."""
    t = np.arange(0.0, 1.0 + 1e-9, 5e-3)
    rec = {"t": t, "U": np.stack([30 * np.sin(40 * t)] * 3, axis=1).clip(-24, 24)}
    m = dict(U_tv=1e3, chattering=True, lost=False)
    fig = plots.limited_voltage_figure({"a": rec, "b": rec}, 24.0, panels={"one": ["a"], "two": ["b"]},
                                       Tc=5e-3, delay=2, metrics={"a": m, "b": dict(m, chattering=False, lost=True)})
    labels = [ln.get_label() for ax in fig.axes for ln in _drawn(ax)]
    assert len(labels) == 4 and all(lb.startswith("a: ") and "chattering" in lb for lb in labels[:2])
    assert all("lost" in lb and "chattering" not in lb for lb in labels[2:])
    assert "delay 2 samples" in fig.get_suptitle() and "Tc = 5 ms" in fig.get_suptitle()
    plots.close(fig)
    fig = plots.limited_voltage_figure({"a": rec, "b": rec}, 24.0)
    assert [len(_drawn(ax)) for ax in fig.axes] == [2, 2]
    plots.close(fig)
