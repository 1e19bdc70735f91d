"""ukjax: simulate, sweep and tune Udwadia-Kalaba adaptive robust control of an omnidirectional robot.

This module is argparse only: it parses the flags, configures JAX (one XLA host device per
core, float64 unless --x32) before any array exists, and calls one shell function per command
(ukjax.app.*) with the parsed flags as keyword arguments. Errors of the user's making (bad
names, values, files, paths) print one line on stderr and exit with status 2.
"""
from __future__ import annotations

import argparse
import os
import sys


def _configure_jax(x32: bool, devices: int | None = None):
    n = devices or os.cpu_count() or 1
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = (flags + f" --xla_force_host_platform_device_count={n}").strip()
    import jax
    jax.config.update("jax_enable_x64", not x32)


def _common(p, trajectory=True, controller=True):
    if trajectory:
        p.add_argument("--trajectory", default="circle", help="circle (eq. 52), square (eq. 53) or unicycle (nonholonomic example)")
    if controller:
        p.add_argument("--controller", default=None, help="arc (adaptive robust) or pid (default: the gains file's controller, else arc)")
    p.add_argument("--gains", metavar="FILE.json", help="JSON file of parameter values (e.g. gains.json written by `ukjax tune`)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="set one parameter (repeatable); see README for names")
    p.add_argument("--T", type=float, default=20.0, help="simulated time [s] (default 20)")
    p.add_argument("--dt", type=float, default=None, help="RK4 step [s] (default 1e-3; 2.5e-4 on the square, see README)")
    p.add_argument("--x32", action="store_true", help="float32 instead of float64 (faster, slightly less accurate)")


def _hardware(p):
    """The hardware flags (issue 10); unset flags take the gains file's settings, else the defaults."""
    p.add_argument("--control-period", type=float, default=None, metavar="SECONDS",
                   help="sampled-data control every Tc seconds, voltages held in between (default 0: continuous)")
    p.add_argument("--delay", type=int, default=None, metavar="N",
                   help="measurement delay in whole control periods (default 0; needs --control-period)")
    p.add_argument("--saturation", default=None, choices=("hard", "smooth"),
                   help="voltage limit U_max (--set U_max=24): hard clip or smooth soft clip (default hard)")
    p.add_argument("--anti-windup", default=None, choices=("none", "freeze"),
                   help="freeze: no adaptation / PID integration while a wheel saturates (default none)")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the usage is one `--help` away)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser():
    from . import __version__
    ap = _Parser(prog="ukjax", description=__doc__.splitlines()[0])
    ap.add_argument("--version", action="version", version=f"ukjax {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("simulate", help="one rollout: metrics.json, trajectory.npz, figures")
    _common(p)
    _hardware(p)
    p.add_argument("--gamma", default="eq51", help="eq51 (scalar alpha, default) or eq50 (3-vector alpha)")
    p.add_argument("--record-every", type=int, default=10, help="record every N steps for plots (default 10)")
    p.add_argument("--out", required=True, metavar="DIR")

    p = sub.add_parser("reproduce", help="the paper's Table 2 and Figs. 2-13, with report.md")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--T", type=float, default=20.0, help="simulated time [s] (default 20)")
    p.add_argument("--dt", type=float, default=None, help="RK4 step [s] (default: per trajectory, 1e-3 circle, 2.5e-4 square)")
    p.add_argument("--x32", action="store_true")
    p.add_argument("--no-sweep", action="store_true", help="skip Figs. 8-9 (the k_a x k_b sweep)")

    p = sub.add_parser("sweep", help="grid / Monte Carlo sweep from a TOML spec, heatmaps")
    p.add_argument("spec", metavar="SPEC.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--resume", action="store_true", help="skip chunks already written in DIR")
    p.add_argument("--devices", type=int, default=None, help="number of devices to shard over (default: all)")
    p.add_argument("--chunk", type=int, default=None, help="rollouts per device per chunk")
    p.add_argument("--x32", action="store_true")
    p.add_argument("--sensitivity", action="store_true", help="also d(metric)/d(grid parameter) by forward mode")
    _hardware(p)
    p.add_argument("--no-progress", action="store_true")

    p = sub.add_parser("tune", help="gradient-based gain tuning with optax")
    _common(p)
    _hardware(p)
    p.add_argument("--params", default=None, help="comma-separated parameters to tune (default: all gains but alpha0)")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--lr", type=float, default=0.05)
    p.add_argument("--robust", type=int, default=None, metavar="N", help="average the objective over N sampled plants")
    p.add_argument("--worst", default="mean", help="robust flavour: mean, cvar (worst 20%% mean) or max")
    p.add_argument("--grad", default="auto", help="gradient: reverse (checkpointed), forward (one tangent per "
                   "gain) or auto (forward for the nominal plant, reverse for --robust batches; default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, metavar="DIR")

    p = sub.add_parser("bounds", help="Theorem 1 as numbers (eqs. 20-21, 47-49), optionally checked by a rollout")
    _common(p, controller=False)
    p.add_argument("--d-bar", type=float, default=None, help="d_bar of eq. (49) (default 2R)")
    p.add_argument("--check", action="store_true", help="simulate and compare ||psi(t)|| with d(r) and T(d_bar, r)")

    p = sub.add_parser("bench", help="benchmarks against peers on this machine")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", required=True, metavar="DIR")
    return ap


#: command -> (module, function) of the shell; called with the parsed flags as keywords
COMMANDS = {
    "simulate": ("ukjax.app.report", "run_simulate_cmd"),
    "reproduce": ("ukjax.app.report", "run_reproduce_cmd"),
    "sweep": ("ukjax.app.sweep", "run"),
    "tune": ("ukjax.app.tune", "run"),
    "bounds": ("ukjax.app.bounds", "run"),
    "bench": ("ukjax.bench", "run"),
}


def main(argv=None):
    args = build_parser().parse_args(argv)
    kwargs = {k: v for k, v in vars(args).items() if k != "command"}
    try:
        _configure_jax(getattr(args, "x32", False), getattr(args, "devices", None))
        import importlib
        module, name = COMMANDS[args.command]
        code = getattr(importlib.import_module(module), name)(**kwargs)
    except (ValueError, OSError) as err:
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"ukjax {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ukjax {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
