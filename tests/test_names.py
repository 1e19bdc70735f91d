"""Shipped specs and gains files can be named from any folder after install (issue 33): a bare
name, with or without its extension, or the repository path the README uses."""
import json
import os

import pytest

from ukjax import specs
from ukjax.app import common
from ukjax.app.sweep import read_spec_text


@pytest.mark.parametrize("name", ["fig8_9", "fig8_9.toml", "sweeps/fig8_9.toml"])
def test_a_shipped_spec_by_name_from_another_folder(tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    assert read_spec_text(name) == open(specs.spec_file("fig8_9.toml"), encoding="utf-8").read()


def test_a_local_file_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "fig8_9.toml").write_text("# mine\n")
    assert read_spec_text("fig8_9.toml") == "# mine\n"


def test_an_unknown_spec_names_the_shipped_ones(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="the shipped specs, by name: .*hardware.toml"):
        read_spec_text("nope")


@pytest.mark.parametrize("name", ["circle_arc_24V_tc5ms", "circle_arc_24V_tc5ms.json",
                                  "ukjax/gains/circle_arc_24V_tc5ms.json"])
def test_a_shipped_gains_file_by_name(tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    want = json.load(open(specs.gains_file("circle_arc_24V_tc5ms")))
    ctrl, values = common.read_gains(name)
    assert ctrl == want["controller"] and values["k_c"] == want["params"]["k_c"]
    assert common.resolve_hardware(name)["control_period"] == want["hardware"]["control_period"]
    assert not os.listdir(tmp_path)
