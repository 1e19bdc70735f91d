"""Every flag has help text; --help shows defaults and choices; errors stay one line. (The docs'
command pages are generated from these parsers, so they and --help agree by construction:
tests/test_docs.py checks every flag is on its page.)"""
import argparse

import pytest

from ukjax import cli

def _subparsers():
    ap = cli.build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return ap, sub.choices


def _flags(parser):
    return {o for a in parser._actions for o in a.option_strings if o not in ("-h", "--help")}


def test_every_flag_and_command_has_help():
    ap, subs = _subparsers()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    assert all(a.help for a in sub._choices_actions), "a command without help"
    for name, parser in subs.items():
        for a in parser._actions:
            assert a.help and a.help.strip(), f"{name} {a.option_strings or a.dest}: no help text"


def test_help_shows_defaults_and_choices(capsys):
    assert cli.main(["simulate", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    assert "(default: 20.0)" in out and "(default: circle)" in out and "(default: eq51)" in out
    assert "{circle,square,unicycle,carts}" in out and "{arc,pid}" in out and "{eq51,eq50}" in out
    assert "{omni,diffdrive,carts}" in out and "{eq29,state-leakage}" in out
    assert "nonholonomic" in out  # unicycle is explained
    assert "ukjax params" in out  # --set points to the names
    assert cli.main(["tune", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "{mean,cvar,max}" in out and "{auto,reverse,forward}" in out
    assert "(default: 100)" in out and "(default: 0.05)" in out


def test_top_level_description_and_version(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "argparse" not in out and "Udwadia-Kalaba" in out
    assert cli.DESCRIPTION.replace("et al.", "et al").count(". ") == 0 and cli.DESCRIPTION.endswith(".")  # one sentence
    for cmd in ("simulate", "compare", "params", "bounds"):
        assert cmd in out
    import jax
    import jaxlib
    from ukjax import __version__
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"ukjax {__version__} (jax {jax.__version__}, jaxlib {jaxlib.__version__})"


def test_choices_match_the_core():
    from ukjax import control, params, sim, system, tune, trajectory
    assert cli.GAMMAS == sim.GAMMAS
    assert cli.WORST == tune.FLAVOURS
    assert set(cli.GRADS) == {"auto", *tune.GRAD_MODES}
    # the omni robot's steps cover its trajectories; the built-in ones are the systems' together
    assert tuple(params.DEFAULT_DT) == system.get("omni").trajectories
    assert set(trajectory.BUILTIN) == {t for n in system.names() for t in system.get(n).trajectories}
    # the CLI's choices are the registries'
    for action in cli.build_parser()._subparsers._group_actions[0].choices["simulate"]._actions:
        if action.dest == "system":
            assert action.metavar == "{" + ",".join(system.names()) + "}"
        if action.dest == "controller":
            assert action.metavar == "{" + ",".join(control.CONTROLLERS) + "}"
        if action.dest == "law":
            assert action.metavar == "{" + ",".join(control.LAWS) + "}"


@pytest.mark.parametrize("argv,msg", [
    (["simulate", "--trajectory", "triangle", "--out", "x"], "unknown trajectory 'triangle'"),
    (["simulate", "--gamma", "eq49", "--out", "x"], "--gamma must be one of eq51, eq50"),
    (["tune", "--grad", "sideways", "--out", "x"], "--grad must be auto, reverse or forward"),
    (["simulate", "--bogus", "--out", "x"], "unrecognized arguments"),
])
def test_usage_errors_are_one_line_exit_2(capsys, tmp_path, monkeypatch, argv, msg):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and msg in err and "see --help" in err, err
    assert not (tmp_path / "x").exists()
