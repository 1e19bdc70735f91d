"""ukjax: simulate, sweep and tune Udwadia-Kalaba adaptive robust control of an omnidirectional robot.

This module is argparse only: it parses the flags, configures JAX (one XLA host device per
core, float64 unless --x32) before any array exists, and calls one shell function per command
(ukjax.app.*) with the parsed flags as keyword arguments. Errors of the user's making (bad
names, values, files, paths) print one line on stderr and exit with status 2.
"""
from __future__ import annotations

import argparse
import os
import re
import sys


DESCRIPTION = ("Simulate, sweep, tune and check the Udwadia-Kalaba adaptive robust control (ARC) of a "
               "three-wheeled omnidirectional robot against PID, after Sun et al. (IEEE Access).")
EPILOG = ("`ukjax COMMAND --help` shows a command's flags with their defaults; `ukjax params` lists "
          "every --set name with its unit and default.")
GAMMAS = ("eq51", "eq50")
WORST = ("mean", "cvar", "max")
GRADS = ("auto", "reverse", "forward")
METHODS = ("auto", "gradient", "cmaes")


def _configure_jax(x32: bool, devices: int | None = None):
    cores = os.cpu_count() or 1
    # one host device per core at most (--devices beyond that, or < 1, is refused by the command)
    n = devices if isinstance(devices, int) and 1 <= devices <= cores else cores
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = (flags + f" --xla_force_host_platform_device_count={n}").strip()
    import jax
    jax.config.update("jax_enable_x64", not x32)
    _configure_cache(jax)


#: XLA_FLAGS entries known good without asking XLA: ukjax's own (ukjax/xla.py) and a plain host
#: device count (what ukjax, its tests and its benchmarks set)
_KNOWN_GOOD_FLAG = re.compile(r"--xla_force_host_platform_device_count=[1-9][0-9]{0,5}")
#: what XLA logs when it refuses XLA_FLAGS (glog lines: "F1222 13:15:17.2 123 file.cc:234] text")
_XLA_LOG = re.compile(r"^[FE]\d{4} [\d:.]+\s+\d+ (?P<file>[\w.]+):\d+\] (?P<msg>.*)$")
_checked_flags: dict = {}  # XLA_FLAGS -> the refusal (None: accepted), once per process


def _check_xla_flags(environ=os.environ) -> None:
    """Raise ValueError (one line) if XLA would refuse the user's XLA_FLAGS.

    XLA parses XLA_FLAGS when JAX starts its first backend, and an unknown flag or a bad value
    is a fatal error there: XLA ends the process itself (LOG(FATAL), exit 1, with its own log
    lines and, for a bad value, its whole flag table), which no Python code can catch, and which
    would come after a command has locked and marked its --out. So when XLA_FLAGS holds anything
    but ukjax's own entries, a short subprocess starts a CPU backend with the same XLA_FLAGS
    first (about 0.7 s), before any command touches its output folder. The backend is not
    started in this process instead: a --distributed run must call jax.distributed.initialize
    before any backend exists. Once this process has a backend, its flags were accepted (and
    later changes have no effect), so nothing is checked. A probe that cannot run, or fails
    without XLA's flag messages, lets the command go on (it then fails as it would have)."""
    flags = environ.get("XLA_FLAGS", "")
    from . import xla
    if all(t == xla.FLAG or _KNOWN_GOOD_FLAG.fullmatch(t) for t in flags.split()) or xla._backends_started():
        return
    if flags not in _checked_flags:
        _checked_flags[flags] = _probe_xla_flags(flags, environ)
    if _checked_flags[flags]:
        raise ValueError(f"XLA_FLAGS is refused by XLA: {_checked_flags[flags]}; fix or unset XLA_FLAGS")


def _probe_xla_flags(flags: str, environ) -> str | None:
    """XLA's reason to refuse ``flags`` (one line), from a fresh process's CPU backend; None if
    it starts (or the probe cannot tell)."""
    import subprocess
    env = dict(environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu", TF_CPP_MIN_LOG_LEVEL="0")
    try:
        p = subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], env=env, text=True,
                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           timeout=120)
    except (OSError, subprocess.SubprocessError):
        return None
    if p.returncode == 0:
        return None
    found = [m for m in map(_XLA_LOG.match, p.stderr.splitlines()) if m]
    flag_msgs = [m for m in found if "flag" in m.group("file")]  # parse_flags_from_env.cc, command_line_flags.cc
    if not flag_msgs:
        return None
    # a bad value: the E line says which ("Couldn't interpret value abc for flag ..."), the F line
    # only that parsing failed; an unknown flag or a stray word: the F line says it
    errors = [m for m in flag_msgs if m.group(0).startswith("E")]
    return (errors or flag_msgs)[0].group("msg").strip().rstrip(".")


#: values of UKJAX_CACHE_DIR that turn the persistent compilation cache off
CACHE_OFF = ("", "0", "off", "none", "no")
#: programs that compile faster than this get no cache entry [s]: none, since even the small
#: eager programs (the plant draws: ~20 of 25-250 ms each) load faster than they compile
CACHE_MIN_COMPILE_S = 0.0


def cache_dir(environ=os.environ) -> str | None:
    """Where compiled programs are kept between runs (None: no cache).

    UKJAX_CACHE_DIR names the folder (one of CACHE_OFF turns the cache off); else
    $XDG_CACHE_HOME/ukjax/xla, else ~/.cache/ukjax/xla. A JAX_COMPILATION_CACHE_DIR set by the
    user is JAX's own and is left alone (None here).
    """
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    d = environ.get("UKJAX_CACHE_DIR")
    if d is None:
        base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        d = os.path.join(base, "ukjax", "xla")
    return None if d.strip().lower() in CACHE_OFF else d


def _configure_cache(jax):
    """JAX's persistent compilation cache: a second run of the same command loads its compiled
    programs instead of compiling them. It holds programs only, so no number depends on it; a
    folder that cannot be created or written (a read-only home) means no cache, silently."""
    d = cache_dir()
    if d is None:
        return
    try:
        os.makedirs(d, exist_ok=True)
    except OSError:
        return
    if not os.access(d, os.W_OK | os.X_OK):
        return
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S)


def _choice(flag, names, message=None):
    """An argparse type that accepts one of ``names`` (shown as {a,b} in the usage) and words a
    wrong value as one line, as the shell would ("unknown trajectory 'x'; known: ...")."""
    def check(value):
        if value not in names:
            raise argparse.ArgumentTypeError(
                (message or "{flag} must be one of {known}, got {value!r}").format(
                    flag=flag, known=", ".join(names), value=value))
        return value
    check.__name__ = flag.lstrip("-")
    return check


def _braces(names):
    return "{" + ",".join(names) + "}"


TRAJECTORY_HELP = ("circle (eq. 52) or square (eq. 53): the paper's paths; unicycle: a nonholonomic "
                   "example (drive forward at 0.5 m/s with no sideways slip, turn at 1 rad/s); carts: the "
                   "carts system's x1 + x2 following 0.2 sin t")


def _common(p, trajectory=True, controller=True):
    from . import control, trajectory as traj
    if trajectory:
        names = tuple(traj.TRAJECTORIES)
        p.add_argument("--trajectory", default=None, metavar=_braces(names),
                       type=_choice("--trajectory", names, "unknown trajectory {value!r}; known: {known}"),
                       help=TRAJECTORY_HELP + " (default: circle); another --system follows its own first "
                       "trajectory by default")
    if controller:
        names = tuple(control.CONTROLLERS)
        p.add_argument("--controller", default=None, metavar=_braces(names),
                       type=_choice("--controller", names, "unknown controller {value!r}; known: {known}"),
                       help="arc (adaptive robust control) or pid (default: the gains file's controller, else arc)")
    p.add_argument("--gains", metavar="FILE.json",
                   help="JSON file of parameter values (e.g. gains.json written by `ukjax tune`); --set wins over it")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="set one parameter (repeatable); `ukjax params` lists the names, units and defaults")
    p.add_argument("--T", type=float, default=20.0, metavar="SECONDS", help="simulated time [s]")
    p.add_argument("--dt", type=float, default=None, metavar="SECONDS",
                   help="RK4 step [s] (default: 1e-3 on the circle and the unicycle, 2.5e-4 on the square)")
    p.add_argument("--x32", action="store_true", help="float32 instead of float64 (faster, within 1%% on the default case)")


def _system_flag(p, help):
    """--system: the system registry's names."""
    from . import system
    names = system.names()
    p.add_argument("--system", default=None, metavar=_braces(names),
                   type=_choice("--system", names, "unknown system {value!r}; known: {known}"), help=help)


def _system(p):
    """--system and --law (issue 31): the registries' names."""
    from . import control, system
    _system_flag(p, "the mechanical system (default: the gains file's, else omni): "
                 + "; ".join(f"{n}: {system.get(n).description}" for n in system.names()))
    laws = tuple(control.LAWS)
    p.add_argument("--law", default="eq29", metavar=_braces(laws),
                   type=_choice("--law", laws, "unknown adaptive law {value!r}; known: {known}"),
                   help="ARC's adaptive law: eq29 (the paper's leakage law) or state-leakage "
                   "(leakage k_b + k_e exp(-||Upsilon||); set k_e)")


def _hardware(p, limit_where="--set U_max=24"):
    """The hardware flags (issue 10); unset flags take the gains file's settings, else the defaults."""
    p.add_argument("--control-period", type=float, default=None, metavar="SECONDS",
                   help="sampled-data control every Tc seconds, voltages held in between (default 0: continuous)")
    p.add_argument("--delay", type=int, default=None, metavar="N",
                   help="measurement delay in whole control periods (default 0; needs --control-period)")
    p.add_argument("--saturation", default=None, choices=("hard", "smooth"),
                   help=f"voltage limit U_max ({limit_where}): hard clip or smooth soft clip (default hard)")
    p.add_argument("--anti-windup", default=None, choices=("none", "freeze"),
                   help="freeze: no adaptation / PID integration while a wheel saturates (default none)")


def _distributed(p):
    """The launch flags of a run over several processes (issue 11, ukjax.app.distributed)."""
    p.add_argument("--distributed", action="store_true",
                   help="one of several processes running this same command (jax.distributed): the batch is "
                   "split over the devices of every process; process 0 writes the files")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="address of process 0, where the processes meet (default: detected on SLURM and other clusters)")
    p.add_argument("--num-processes", type=int, default=None, metavar="N",
                   help="number of processes (default: detected on SLURM and other clusters)")
    p.add_argument("--process-id", type=int, default=None, metavar="I",
                   help="this process's number, 0 to N-1 (default: detected on SLURM and other clusters)")
    p.add_argument("--init-timeout", type=float, default=None, metavar="SECONDS",
                   help="how long to wait for every process to connect before giving up with one line "
                   "(default 120)")


class _Formatter(argparse.HelpFormatter):
    """Help with each flag's default appended, unless it has none (None, False) or says it."""

    def _get_help_string(self, action):
        h = action.help or ""
        if (action.default is None or action.default is False or action.default == argparse.SUPPRESS
                or not action.option_strings
                or "default" in h or "%(default)" in h):
            return h
        return h + " (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the usage is one `--help` away) and defaults in the help."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)
        # negative numbers (-1e-3, -.5, -inf) are values, not flags: the command rejects them for what they are
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|nan)$", re.I)

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def version_line() -> str:
    """What `ukjax --version` prints: ukjax's version and the jax and jaxlib it runs on."""
    from importlib import metadata
    from ._version import __version__

    def dist(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "not installed"
    return f"ukjax {__version__} (jax {dist('jax')}, jaxlib {dist('jaxlib')})"


def build_parser():
    ap = _Parser(prog="ukjax", description=DESCRIPTION, epilog=EPILOG)
    ap.add_argument("--version", action="version", version=version_line(),
                    help="print ukjax's version with the jax and jaxlib versions, and exit")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    p = sub.add_parser("simulate", help="one rollout: metrics.json, trajectory.npz, figures")
    _common(p)
    _system(p)
    _hardware(p)
    p.add_argument("--gamma", default="eq51", metavar=_braces(GAMMAS), type=_choice("--gamma", GAMMAS),
                   help="the adaptive law's Gamma: eq51 (one scalar alpha) or eq50 (a 3-vector alpha)")
    p.add_argument("--record-every", type=int, default=None, metavar="N",
                   help="store every N-th RK4 step in trajectory.npz and the figures (default 10, fewer for short runs)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for metrics.json, trajectory.npz and the PNG figures (created)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace another run's outputs in DIR (removes only the files ukjax writes)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress lines on stderr (they are off anyway when stderr is not a terminal)")

    p = sub.add_parser("reproduce", help="the paper's Table 2 and Figs. 2-13, with report.md")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for table2.json/.md, fig02.png ... fig13.png and report.md (created)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace another run's outputs in DIR (removes only the files ukjax writes)")
    p.add_argument("--T", type=float, default=20.0, metavar="SECONDS", help="simulated time of every run [s]")
    p.add_argument("--dt", type=float, default=None, metavar="SECONDS",
                   help="RK4 step [s] (default: per trajectory, 1e-3 circle, 2.5e-4 square)")
    p.add_argument("--x32", action="store_true", help="float32 instead of float64")
    p.add_argument("--no-sweep", action="store_true", help="skip Figs. 8-9 (the k_a x k_b sweep)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress lines on stderr (they are off anyway when stderr is not a terminal)")

    p = sub.add_parser("sweep", help="grid / Monte Carlo sweep from a TOML spec, heatmaps")
    p.add_argument("spec", metavar="SPEC.toml", help="the sweep spec: a TOML file, or a shipped spec by name (`ukjax list`; e.g. fig8_9); format: docs, Sweeps and heatmaps")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for results.npz/.csv, meta.json, heatmaps and chunks/ (created)")
    p.add_argument("--resume", action="store_true", help="skip chunks already written in DIR")
    p.add_argument("--overwrite", action="store_true",
                   help="replace another run's outputs in DIR (removes only the files ukjax writes)")
    p.add_argument("--devices", type=int, default=None, metavar="N",
                   help="number of devices to shard over, per process with --distributed (default: all)")
    p.add_argument("--chunk", type=int, default=None, metavar="N", help="rollouts per device per chunk (default 1024)")
    p.add_argument("--x32", action="store_true", help="float32 instead of float64")
    p.add_argument("--sensitivity", action="store_true", help="also d(metric)/d(grid parameter) by forward mode")
    _system_flag(p, "the spec's mechanical system (default: the spec's [sweep] system, else omni)")
    _hardware(p, limit_where="a spec's [fixed] U_max = 24")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar on stderr (it is off anyway when stderr is not a terminal)")
    p.add_argument("--shard", default=None, metavar="I/N",
                   help="run only part I of N of the grid (1 <= I <= N, e.g. a SLURM array index) into DIR; "
                   "`ukjax merge` joins the N folders (docs/job-arrays.md)")
    _distributed(p)

    p = sub.add_parser("merge", help="join the --shard folders of one sweep into one sweep folder")
    p.add_argument("dirs", nargs="+", metavar="DIR", help="the shard folders (`ukjax sweep ... --shard I/N`), all N")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for the merged sweep: results, heatmaps, results.nc, explore.html (created)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace another run's outputs in DIR (removes only the files ukjax writes)")
    p.add_argument("--devices", type=int, default=None, metavar="N",
                   help="devices for the dt/2 check of the best cells (default: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")

    p = sub.add_parser("explore", help="rewrite explore.html (the interactive explorer) of a finished sweep")
    p.add_argument("folder", metavar="DIR", help="a folder written by `ukjax sweep` (or `ukjax merge`)")

    p = sub.add_parser("tune", help="gain tuning: gradient (optax) where the gradient is informative, else CMA-ES")
    _common(p)
    _system(p)
    _hardware(p)
    p.add_argument("--params", default=None, metavar="NAME,NAME,...",
                   help="comma-separated parameters to tune (default: all the controller's gains but alpha0)")
    p.add_argument("--steps", type=int, default=100, metavar="N", help="optimiser (adam) steps, or CMA-ES generations")
    p.add_argument("--lr", type=float, default=0.05,
                   help="adam learning rate, on log(gain); the gradient check measures over adam's first step, "
                   "lr on every log gain")
    p.add_argument("--method", default="auto", metavar=_braces(METHODS),
                   type=_choice("--method", METHODS, "--method must be auto, gradient or cmaes, got {value!r}"),
                   help="gradient (adam), cmaes (CMA-ES, evosax) or auto: the gradient where it predicts J's change "
                   "over a step (summary.json: gradient_check), else CMA-ES")
    p.add_argument("--population", type=int, default=None, metavar="N",
                   help="CMA-ES candidates per generation, evaluated as one batch (default 16; >= 2)")
    p.add_argument("--box", type=float, default=None, metavar="F",
                   help="CMA-ES searches each gain within start/F .. start*F (default e^3 = 20.1; > 1); "
                   "its initial step size is log(F)/3 in log(gain)")
    p.add_argument("--robust", type=int, default=None, metavar="N", help="average the objective over N sampled plants")
    p.add_argument("--noise-seeds", type=int, default=None, metavar="N",
                   help="with measurement noise: tune the mean objective over N noise seeds (x the --robust plants)")
    p.add_argument("--worst", default="mean", metavar=_braces(WORST), type=_choice("--worst", WORST),
                   help="robust flavour: mean, cvar (mean of the worst 20%%) or max, over the --robust plants")
    p.add_argument("--grad", default="auto", metavar=_braces(GRADS),
                   type=_choice("--grad", GRADS, "--grad must be auto, reverse or forward, got {value!r}"),
                   help="gradient: reverse (checkpointed), forward (one tangent per gain) or auto "
                   "(reverse: the cheaper on every batch size measured)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="random seed of the --robust and held-out plants (and of their measurement noise)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for gains.json, history.csv, summary.json, run.json and figures (created)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace another run's outputs in DIR (removes only the files ukjax writes)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar on stderr (it is off anyway when stderr is not a terminal)")
    _distributed(p)
    p.add_argument("--devices", type=int, default=None, metavar="N",
                   help="CPU host devices to shard the --robust plants over, per process (default: one per core)")

    p = sub.add_parser("front", help="Pareto front of two or three metrics over the gains (batched CMA-ES runs)")
    _common(p)
    _hardware(p)
    p.add_argument("--objectives", required=True, metavar="METRIC,METRIC[,METRIC]",
                   help="two or three metrics to minimise, e.g. e_ss_rms,U_rms or e_ss_rms,U_rms,U_tv "
                   "(any float metric of `ukjax simulate`, or objective)")
    p.add_argument("--params", default=None, metavar="NAME,NAME,...",
                   help="comma-separated gains to search (default: all the controller's gains but alpha0)")
    p.add_argument("--generations", type=int, default=32, metavar="N", help="CMA-ES generations")
    p.add_argument("--runs", type=int, default=None, metavar="N",
                   help="CMA-ES runs, one scalarisation each, evaluated as one batch (default 8; 10 for three "
                   "objectives, rounded up to a lattice of the simplex)")
    p.add_argument("--population", type=int, default=16, metavar="N", help="candidates per run and generation")
    p.add_argument("--box", type=float, default=None, metavar="F",
                   help="each gain within start/F .. start*F, as tune's (default e^3 = 20.1; > 1)")
    p.add_argument("--points", type=int, default=12, metavar="N",
                   help="front points written, spread along the front (the extremes kept)")
    p.add_argument("--robust", type=int, default=None, metavar="N",
                   help="minimise the mean metrics over N sampled plants (front.csv: nominal values, mean_* columns)")
    p.add_argument("--noise-seeds", type=int, default=None, metavar="N",
                   help="with measurement noise: the mean over N noise seeds (x the --robust plants)")
    p.add_argument("--tuned", default=None, metavar="FILE.json",
                   help="a `ukjax tune` gains file to mark on front.png (its gains, this run's plant and hardware; "
                   "default: the shipped tune result of this setting, if any)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed of CMA-ES and the --robust plants")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for front.csv, points/, front.png, summary.json and run.json (created)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace another run's outputs in DIR (removes only the files ukjax writes)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar on stderr (it is off anyway when stderr is not a terminal)")

    p = sub.add_parser("bounds", help="Theorem 1 as numbers (eqs. 20-21, 47-49), optionally checked by a rollout")
    _common(p, controller=False)
    p.add_argument("--d-bar", type=float, default=None, metavar="X", help="d_bar of eq. (49) (default 2R)")
    p.add_argument("--check", action="store_true", help="simulate and compare ||psi(t)|| with d(r) and T(d_bar, r)")
    p.add_argument("--json", dest="as_json", action="store_true", help="print the full result as JSON instead of the table")

    p = sub.add_parser("bench", help="benchmarks against peers on this machine")
    p.add_argument("--quick", action="store_true", help="small batches and short horizons (under 3 minutes)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for results.json, RESULTS.md and scaling.png (created)")

    p = sub.add_parser("params", help="every --set name with its unit, default per trajectory and controller")
    p.add_argument("--json", dest="as_json", action="store_true", help="print the table as JSON")
    _system_flag(p, "list another system's parameters (default: omni, the paper's robot)")

    p = sub.add_parser("list", help="the sweep specs and gains files that ship with ukjax, by name")
    p.add_argument("--json", dest="as_json", action="store_true", help="print them as JSON, with each file's path")

    p = sub.add_parser("compare", help="overlay runs (simulate or tune folders): compare.png, compare.md, compare.csv")
    p.add_argument("runs", nargs="+", metavar="DIR", help="run folders written by `ukjax simulate` (or `ukjax tune`)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for compare.md, compare.csv and compare.png (created)")
    p.add_argument("--labels", default=None, metavar="A,B,...", help="one label per run (default: the folder names)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress lines on stderr (they are off anyway when stderr is not a terminal)")
    return ap


#: command -> (module, function) of the shell; called with the parsed flags as keywords
COMMANDS = {
    "simulate": ("ukjax.app.report", "run_simulate_cmd"),
    "reproduce": ("ukjax.app.report", "run_reproduce_cmd"),
    "sweep": ("ukjax.app.sweep", "run"),
    "merge": ("ukjax.app.merge", "run"),
    "explore": ("ukjax.app.explore", "run"),
    "tune": ("ukjax.app.tune", "run"),
    "front": ("ukjax.app.front", "run"),
    "bounds": ("ukjax.app.bounds", "run"),
    "bench": ("ukjax.bench.harness", "run"),
    "params": ("ukjax.app.params_cmd", "run"),
    "compare": ("ukjax.app.compare", "run"),
    "list": ("ukjax.app.list_cmd", "run"),
}


def main(argv=None):
    from .app import signals  # Ctrl-C: 130, SIGTERM: 143, one line, from the first flag parsed on
    with signals.handled():
        cmd = "ukjax"
        try:
            try:
                args = build_parser().parse_args(argv)
            except SystemExit as exc:  # --help, --version, or a usage error (already printed, one line)
                return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
            cmd = f"ukjax {args.command}"
            kwargs = {k: v for k, v in vars(args).items() if k != "command"}
            if kwargs.get("trajectory", "") is None and "system" not in kwargs:  # commands with --system resolve it
                kwargs["trajectory"] = "circle"
            signals.checkpoint("start")
            try:
                _check_xla_flags()  # before any command touches its --out (XLA would end the process later)
                _configure_jax(getattr(args, "x32", False), getattr(args, "devices", None))
                import importlib
                module, name = COMMANDS[args.command]
                code = getattr(importlib.import_module(module), name)(**kwargs)
            except (ValueError, OSError) as err:
                msg = str(err).splitlines()[0] if str(err) else type(err).__name__
                from .app.messages import way_out
                with signals.deferred():
                    print(f"{cmd}: error: {way_out(args.command, msg)}", file=sys.stderr)
                return 2
            return int(code or 0)
        except KeyboardInterrupt as err:  # a command may say what is kept and how to go on (SIGTERM: 143)
            with signals.deferred(drop=True):  # a second Ctrl-C while this line is printed: the same line
                print(f"{cmd}: {getattr(err, 'what', 'interrupted')}" + (f"; {err}" if str(err) else ""),
                      file=sys.stderr)
            return getattr(err, "exit_code", signals.SIGINT_EXIT)


def entry():
    """The ``ukjax`` command: main(), then leave without the interpreter's teardown.

    Every output is written, renamed into place and closed by the time main() returns; what is
    left is tearing down JAX's runtime and the interpreter's modules, about 1 s after a tune.
    Standard output and
    error are flushed first; a process of a jax.distributed run, or one whose streams cannot
    be flushed (a closed pipe), exits the usual way.
    """
    try:
        code = main()
    except KeyboardInterrupt as err:  # a signal in the instant main() returned: still one line, its status
        print(f"ukjax: {getattr(err, 'what', 'interrupted')}", file=sys.stderr)
        code = getattr(err, "exit_code", 130)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except Exception:
        sys.exit(code)
    dist = sys.modules.get("jax._src.distributed")
    if dist is not None and getattr(dist.global_state, "client", None) is not None:
        sys.exit(code)
    os._exit(code)


if __name__ == "__main__":
    entry()
