"""Sweep specs as data: parsing and validation, grid rows, Monte Carlo samples, reductions.

The pure core of ``ukjax sweep`` (no files, no printing, no progress bars, no figures; the shell
in ukjax/app/sweep.py reads the spec file, runs the chunks, writes the results and heatmaps).

A spec (see sweeps/*.toml and the README) names a trajectory and controller ([sweep]), fixed
parameters ([fixed]), grid axes ([grid]: lists or ranges), an optional Monte Carlo sample of
uncertain parameters crossed with the grid ([random]) and heatmaps ([[heatmap]]). Rollouts are
the rows of the flattened grid (C order, the sample index last); batch.py runs them chunk by chunk.

A [[heatmap]] names x, y, metric, and how the other axes go (reduce = min|mean|max, or at =
{axis = value}); after that reduction, optionally: mask = "METRIC OP NUMBER" (OP one of <, <=,
>, >=; the cells where it holds are masked, i.e. hatched and never best; the mask's metric is
reduced as the map's), best = "min" | "max" (the best cell the mask leaves: best_cell), and
mark = {X = value, Y = value, label = "..."} (a point inside the grid's range, e.g. the paper's
gains). mask_map and best_cell compute them; heatmap_panels hands them to plots.sweep_heatmaps.

Flagged cells (issue 28). A cell is flagged (flag_map) when any of its rollouts, after the
panel's ``at`` slice, is chattering or lost (FLAGGED; a diverged rollout is lost too, so a cell
where only some rollouts diverged is flagged; one where all diverged has no value and its own
mark). A flagged cell keeps its value but is hatched with the mask (the mask text gains what
the flagged cells hold: "U_peak > 24 V; chattering or lost", "...; diverged" for some diverged
rollouts) and is never the best cell. Without such flags in the results (older
results.npz) only the diverged rollouts flag a cell.

The dt/2 check (issue 28). After a sweep the shell re-runs the rollouts of each best cell with
the step halved (half_step: the static Config with dt = step / 2, so that a control period
stays a whole multiple of the step) through the same batch functions, and reduces them as the
panel does (dt_check_plan, cell_value, dt_check_record); meta.json keeps the records and a
panel whose metric moved more than DT_CHECK_TOL says so in its title (dt_check_text).

Library use: ``parse_spec(dict)`` or ``parse_toml(text)`` give a validated Spec;
``row_values(spec, start, stop)`` the parameter values of rollouts [start, stop) and
``base_params(spec)`` the rest, for ``batch.run_batch``; ``shape_results`` turns the flat
outputs into arrays shaped like the grid; ``reduce_map`` and ``heatmap_panels`` give the data
of a heatmap. A spec that omits dt runs at the trajectory's default step (params.default_dt),
as ``ukjax simulate`` does.

Hardware (issue 10). [sweep] takes the static settings control_period, delay, saturation and
anti_windup (the command's flags override them). U_max, noise_q, noise_v and noise_seed are
ordinary parameters ([fixed], [grid], [random]; noise_seed not [random]); the static stages
they need (sim.with_hardware) are compiled in when any value of the spec needs them. A [grid]
may run over control_period and delay: these static axes are moved to the front of the result
axes (Spec.axes), so that the rollouts of one static value are contiguous rows; each such group
has its own Config (``Spec.configs``, one compile each). The row index of the result arrays is
the global rollout index that keys the measurement noise.
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import re
import tomllib
from typing import NamedTuple, Optional

import numpy as np

from .metrics import FLAG_METRICS
from .params import MAY_BE_INF, PARAM_NAMES, default_params, unused_params, validate
from .sim import METRIC_NAMES, Config, check_run

TABLES = ("sweep", "fixed", "grid", "random", "heatmap")
SWEEP_KEYS = ("trajectory", "controller", "gamma", "system", "law", "T", "dt", "max_state",
              "control_period", "delay", "saturation", "anti_windup")
#: [sweep] keys that are the hardware settings (the command's flags override them)
HARDWARE_KEYS = ("control_period", "delay", "saturation", "anti_windup")
HARDWARE_DEFAULTS = {"control_period": 0.0, "delay": 0, "saturation": "hard", "anti_windup": "none"}
#: static Config fields a [grid] may run over (one compile per distinct value)
STATIC_AXES = ("control_period", "delay")
REDUCE = ("min", "mean", "max")
#: metrics a heatmap may show (every float metric of a batch: sim.rollout's and the objective)
FLOAT_METRICS = tuple(m for m in METRIC_NAMES if m not in FLAG_METRICS) + ("objective",)


def float_metrics(cfg=None) -> tuple:
    """The float metrics of a Config's system (FLOAT_METRICS for the omni robot)."""
    if cfg is None or cfg.system.name == "omni":
        return FLOAT_METRICS
    return tuple(m for m in cfg.metric_names if m not in FLAG_METRICS) + ("objective",)
#: boolean outputs (per rollout): settled, chattering, lost, hardware, diverged
FLAGS = tuple(FLAG_METRICS)
#: the flags that keep a cell from being a heatmap's best cell (any of its rollouts raised; a
#: diverged rollout counts as lost, as metrics.py defines it): hatched with the mask
FLAGGED = ("chattering", "lost")
#: the best cell's panel metric may move by this fraction at dt/2 before its title says so
DT_CHECK_TOL = 0.01

#: units of the parameters and metrics, for axis labels
UNITS = {
    "m": "kg", "dm": "kg", "I": "kg m$^2$", "L": "m", "T1": "N/V", "T2": "N s/m", "dT1": "-", "dT2": "-",
    "fx": "N", "fy": "N", "ftheta": "N m", "Omega": "-", "k_c": "1/s", "eps": "-", "k_a": "-",
    "k_b": "1/s", "lam": "1/s", "alpha0": "-", "Kp": "1/s$^2$", "Ki": "1/s$^3$", "Kd": "1/s",
    "t_s": "s", "x0": "m", "y0": "m", "theta0": "rad", "vx0": "m/s", "vy0": "m/s", "omega0": "rad/s",
    "e_x_rms": "m", "e_y_rms": "m", "e_rms": "m", "e_ss_rms": "m", "e_max": "m",
    "U_A_rms": "V", "U_B_rms": "V", "U_C_rms": "V", "U_rms": "V", "U_tv": "V/s", "U_peak": "V",
    "alpha_max": "-", "objective": "-",
    "U_max": "V", "noise_q": "m, rad", "noise_v": "m/s, rad/s", "noise_seed": "-",
    "control_period": "s", "delay": "periods",
    "U_peak_ss": "V", "U_cmd_peak": "V", "sat_frac": "-", "U_excess2": "V$^2$",
    "t_settle": "s", "overshoot": "m", "settle_band": "m",
}

#: what each heatmap metric is (the panel titles)
METRIC_TEXT = {
    "e_x_rms": "RMS error in X", "e_y_rms": "RMS error in Y", "e_rms": "RMS tracking error",
    "e_ss_rms": r"RMS error after $t_s$", "e_max": r"max $\|e\|$ after $t_s$",
    "U_A_rms": "RMS voltage, wheel A", "U_B_rms": "RMS voltage, wheel B", "U_C_rms": "RMS voltage, wheel C",
    "U_rms": "RMS wheel voltage", "U_tv": r"voltage activity after $t_s$",
    "U_peak": "peak wheel voltage", "alpha_max": r"max $\tilde\alpha$", "U_peak_ss": r"peak voltage after $t_s$",
    "U_cmd_peak": "peak commanded voltage", "sat_frac": "fraction of time saturated",
    "U_excess2": r"mean squared excess over $U_{\max}$", "t_settle": "settling time",
    "overshoot": "overshoot after entering the band", "objective": "J, tracking and voltage cost",
}
#: metrics drawn with a log colour scale wherever they appear (when every value is > 0): the
#: tracking errors, whose maps span decades in one sweep and a few percent in another; the
#: others follow the data (log when positive and spanning more than a factor 20)
LOG_COLOUR_METRICS = ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max", "overshoot")
#: a [[heatmap]] name: it becomes NAME.png in the output folder (the same plain names the output
#: folder's run marker may list, app/files.PLAIN_NAME_RE)
HEATMAP_NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+=,-]*")

#: the comparisons a [[heatmap]] mask may use
MASK_OPS = {"<": np.less, "<=": np.less_equal, ">": np.greater, ">=": np.greater_equal}
BEST = ("min", "max")
_MASK_RE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=|<|>)\s*"
                      r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$")


class Spec(NamedTuple):
    """A validated sweep spec."""
    cfg: Config
    fixed: dict          # {name: float}
    grid: dict           # {name: 1-D float array}, in spec order
    log_axes: tuple      # grid names drawn on log axes (log ranges, log-spaced lists)
    random: Optional[dict]  # {'n', 'seed', 'dists': {name: (kind, a, b)}} or None
    heatmaps: tuple      # dicts: x, y, metric, reduce, at, name
    resolved: dict       # JSON-able resolved spec (meta.json, fingerprint)
    text: Optional[str]  # the TOML text as given (copied beside the results), or None
    warnings: tuple = ()  # one-line messages for the user (e.g. a [fixed] value the controller ignores)
    static: tuple = ()   # the grid axes that are static Config fields (control_period, delay), first in grid
    configs: tuple = ()  # one Config per static group (row-major over the static axes); () means (cfg,)

    @property
    def axes(self) -> tuple:
        """Names of the result axes: the grid axes, then 'sample' when there is a [random] table."""
        return tuple(self.grid) + (("sample",) if self.random else ())

    @property
    def shape(self) -> tuple:
        return tuple(len(v) for v in self.grid.values()) + ((self.random["n"],) if self.random else ())

    @property
    def n(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def swept(self) -> tuple:
        """Per-rollout Params fields: grid names (static axes aside), then the random ones."""
        return (tuple(k for k in self.grid if k not in self.static)
                + (tuple(self.random["dists"]) if self.random else ()))

    @property
    def groups(self) -> tuple:
        """The Config of each static group (one compile each), in row order."""
        return self.configs or (self.cfg,)

    @property
    def group_size(self) -> int:
        """Rollouts per static group (contiguous rows: group g is [g * size, (g + 1) * size))."""
        return self.n // len(self.groups)


# ---------------------------------------------------------------- spec parsing and validation

def _num(x, what, inf_ok=False):
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ValueError(f"{what} must be a number, got {x!r}")
    if inf_ok and x == math.inf:  # U_max = inf: no limit
        return math.inf
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {x!r}")
    return float(x)


def _int(x, what, lo=1, hi=None):
    if isinstance(x, bool) or not isinstance(x, int):
        raise ValueError(f"{what} must be an integer, got {x!r}")
    if (lo, hi) == (0, SEED_MAX) and not 0 <= x <= SEED_MAX:
        raise ValueError(f"{what} must be an integer in 0..2^63-1, got {x}")
    if x < lo:
        raise ValueError(f"{what} must be >= {lo}, got {x}")
    if hi is not None and x > hi:
        raise ValueError(f"{what} must be <= {hi}, got {x}")
    return x


#: the largest seed a spec may give ([random] seed): seeds are integers in 0..2^63-1
SEED_MAX = 2 ** 63 - 1


def _param_name(name, table, names=PARAM_NAMES):
    if name in STATIC_AXES:
        raise ValueError(f"[{table}]: {name} is a static setting: give it in [sweep] (or as a [grid] axis)")
    if name not in names:
        raise ValueError(f"[{table}]: unknown parameter {name!r}; known: {', '.join(names)}")
    return name


#: the most rollouts one sweep may hold (row indices are int64; far beyond any machine's memory)
MAX_ROLLOUTS = 2 ** 40


def _axis_len(v) -> int:
    """The length a [grid] entry will have, before its values are built (1 when malformed:
    _grid_axis reports it)."""
    if isinstance(v, list):
        return max(1, len(v))
    if isinstance(v, dict):
        num = v.get("num")
        if isinstance(num, int) and not isinstance(num, bool) and num >= 1:
            return num
    return 1


def _sorted_unique(name, vals):
    """Grid values in increasing order (rows, results and heatmaps are keyed by the sorted axis);
    a value given twice is an error (the same rollouts twice, overlapping heatmap cells)."""
    order = np.sort(vals)
    same = order[1:] == order[:-1]
    if same.any():
        raise ValueError(f"[grid] {name}: the value {float(order[1:][same][0]):g} is given more than once")
    return order


def _grid_axis(name, v):
    """(values, is_log) of one [grid] entry: a list of numbers or {start, stop, num, scale}.
    The values come back sorted (increasing); repeated values are an error."""
    vals, is_log = _grid_values(name, v)
    return _sorted_unique(name, vals), is_log


def _grid_values(name, v):
    if isinstance(v, list):
        if not v:
            raise ValueError(f"[grid] {name}: empty list")
        vals = np.array([_num(x, f"[grid] {name} entry", inf_ok=name in MAY_BE_INF) for x in v])
        return vals, _looks_log(vals)
    if isinstance(v, dict):
        extra = sorted(set(v) - {"start", "stop", "num", "scale"})
        if extra:
            raise ValueError(f"[grid] {name}: unknown key {extra[0]!r} (use start, stop, num, scale)")
        for k in ("start", "stop", "num"):
            if k not in v:
                raise ValueError(f"[grid] {name}: range needs {k!r}")
        a, b = _num(v["start"], f"[grid] {name}.start"), _num(v["stop"], f"[grid] {name}.stop")
        num = _int(v["num"], f"[grid] {name}.num")
        scale = v.get("scale", "linear")
        if scale not in ("linear", "log"):
            raise ValueError(f"[grid] {name}.scale must be 'linear' or 'log', got {scale!r}")
        if scale == "log":
            if a <= 0 or b <= 0:
                raise ValueError(f"[grid] {name}: a log range needs start and stop > 0, got {a}, {b}")
            return np.geomspace(a, b, num), True
        return np.linspace(a, b, num), False
    raise ValueError(f"[grid] {name}: expected a list or a {{start, stop, num, scale}} table, got {v!r}")


def _looks_log(v) -> bool:
    """A listed axis is drawn on a log scale only when it is positive and geometric: two values
    at least 10x apart, or three or more whose ratios of neighbours are within a factor 2.5 of
    each other in log terms (1-2-5 and 1-3-10 series count; [1, 2, 4] does) and clearly more
    even than their differences (the spread of the log steps at most half that of the steps:
    [1, 2, 3] and [12, 18, 24, 36, 48] stay linear)."""
    v = np.sort(np.asarray(v, float))
    if v.size < 2 or not np.isfinite(v).all() or v[0] <= 0:
        return False
    if v.size == 2:
        return bool(v[1] / v[0] >= 10)
    steps = np.diff(np.log(v))
    if steps.min() <= 0 or steps.max() / steps.min() > 2.5:
        return False
    cv = lambda d: float(np.std(d) / np.mean(d))  # noqa: E731
    return bool(cv(steps) <= 0.5 * cv(np.diff(v)))


def _distribution(name, v):
    if not isinstance(v, dict) or len(v) != 1:
        raise ValueError(f"[random] {name}: expected {{uniform = [lo, hi]}} or {{normal = [mean, std]}}")
    (kind, args), = v.items()
    if kind not in ("uniform", "normal"):
        raise ValueError(f"[random] {name}: unknown distribution {kind!r} (use uniform or normal)")
    if not isinstance(args, list) or len(args) != 2:
        raise ValueError(f"[random] {name}.{kind} must be a list of two numbers")
    a, b = (_num(x, f"[random] {name}.{kind}") for x in args)
    if kind == "uniform" and not a <= b:
        raise ValueError(f"[random] {name}: uniform needs lo <= hi, got [{a}, {b}]")
    if kind == "normal" and b < 0:
        raise ValueError(f"[random] {name}: normal needs std >= 0, got {b}")
    return (kind, a, b)


def sample_random(random: dict) -> dict:
    """The Monte Carlo samples {name: (n,) array}, drawn from numpy's default_rng(seed) in spec order."""
    rng = np.random.default_rng(random["seed"])
    out = {}
    for name, (kind, a, b) in random["dists"].items():
        out[name] = rng.uniform(a, b, random["n"]) if kind == "uniform" else rng.normal(a, b, random["n"])
    return out


def _check_values(trajectory, fixed, grid, samples, system=None):
    """Every value that can occur must pass params.validate (per field; coupled checks at the extremes)."""
    try:
        default_params(trajectory, system=system, **fixed)
        values = dict(grid, **samples)
        seeds = np.asarray(values.get("noise_seed", []), float)
        if np.any(seeds != np.round(seeds)):
            bad = seeds[seeds != np.round(seeds)][0]
            raise ValueError(f"parameter noise_seed must be an integer in [0, 2^32), got {bad}")
        for name, vals in values.items():
            for v in (float(np.min(vals)), float(np.max(vals))):
                default_params(trajectory, system=system, **{**fixed, name: v})
        # |dm| < m couples two fields: check the worst case over the swept values
        base = default_params(trajectory, system=system, **fixed)
        mass = getattr(system, "mass", "m")
        if "dm" in base._fields and mass in base._fields:
            dm = values.get("dm", np.array([base.dm]))
            m = values.get(mass, np.array([getattr(base, mass)]))
            validate(base._replace(**{"dm": float(np.max(np.abs(dm))), mass: float(np.min(m))}))
    except ValueError as err:
        raise ValueError(f"spec: {err}") from None


def _heatmap(i, h, grid, floats=FLOAT_METRICS):
    if not isinstance(h, dict):
        raise ValueError(f"[[heatmap]] {i + 1}: expected a table")
    extra = sorted(set(h) - {"x", "y", "metric", "reduce", "at", "name", "mask", "best", "mark"})
    if extra:
        raise ValueError(f"[[heatmap]] {i + 1}: unknown key {extra[0]!r}")
    for k in ("x", "y", "metric"):
        if k not in h:
            raise ValueError(f"[[heatmap]] {i + 1}: needs {k!r}")
    x, y, metric = h["x"], h["y"], h["metric"]
    for k, ax in (("x", x), ("y", y)):
        if ax not in grid:
            raise ValueError(f"[[heatmap]] {i + 1}: {k} = {ax!r} is not a grid axis ({', '.join(grid) or 'none'})")
    if x == y:
        raise ValueError(f"[[heatmap]] {i + 1}: x and y must differ")
    if metric not in floats:
        raise ValueError(f"[[heatmap]] {i + 1}: unknown metric {metric!r}; known: {', '.join(floats)}")
    reduce = h.get("reduce", "mean")
    if reduce not in REDUCE:
        raise ValueError(f"[[heatmap]] {i + 1}: reduce must be one of {', '.join(REDUCE)}, got {reduce!r}")
    at = h.get("at", {})
    if not isinstance(at, dict):
        raise ValueError(f"[[heatmap]] {i + 1}: at must be a table {{name = value}}")
    at_idx = {}
    for name, v in at.items():
        if name not in grid or name in (x, y):
            raise ValueError(f"[[heatmap]] {i + 1}: at.{name}: not a grid axis other than x and y")
        v = _num(v, f"[[heatmap]] {i + 1}: at.{name}")
        hit = np.flatnonzero(np.isclose(grid[name], v, rtol=1e-9, atol=0.0))
        if not hit.size:
            raise ValueError(f"[[heatmap]] {i + 1}: at.{name} = {v} is not a value of the grid")
        at_idx[name] = int(hit[0])
    name = h.get("name", f"heatmap_{i + 1}_{metric}_{y}_vs_{x}")
    if not isinstance(name, str) or not HEATMAP_NAME_RE.fullmatch(name):
        raise ValueError(f"[[heatmap]] {i + 1}: name must be a plain file name (letters, digits and _ . + = , -, "
                         f"not starting with a dot; no glob characters, separators or spaces), got {name!r}")
    if len(name.encode("utf-8", "surrogatepass")) > 200:
        raise ValueError(f"[[heatmap]] {i + 1}: name is too long ({len(name)} characters; at most 200 bytes)")
    where = f"[[heatmap]] {i + 1}"
    best = h.get("best")
    if best is not None and best not in BEST:
        raise ValueError(f"{where}: best must be \"min\" or \"max\" (the best cell the mask leaves), got {best!r}")
    return dict(x=x, y=y, metric=metric, reduce=reduce, at=at_idx, name=name,
                mask=_mask(where, h.get("mask"), floats), best=best, mark=_mark(where, h.get("mark"), x, y, grid))


def _mask(where, text, floats=FLOAT_METRICS):
    """[[heatmap]] mask = "METRIC OP NUMBER" -> (metric, op, value), or None."""
    if text is None:
        return None
    hint = ('mask must be "METRIC OP NUMBER" with OP one of <, <=, >, >= (the cells where it holds '
            'are hatched), e.g. mask = "U_peak > 24"')
    if not isinstance(text, str):
        raise ValueError(f"{where}: {hint}; got {text!r}")
    m = _MASK_RE.match(text)
    if not m:
        raise ValueError(f"{where}: {hint}; got {text!r}")
    metric, op, value = m.group(1), m.group(2), float(m.group(3))
    if metric not in floats:
        raise ValueError(f"{where}: mask: unknown metric {metric!r}; known: {', '.join(floats)}")
    if not math.isfinite(value):
        raise ValueError(f"{where}: mask: the number must be finite, got {m.group(3)}")
    return (metric, op, value)


def _mark(where, mark, x, y, grid):
    """[[heatmap]] mark = {X = value, Y = value, label = "..."} -> {x, y, label}, or None: a
    point drawn on the map (e.g. the paper's gains), inside the grid's range on both axes."""
    if mark is None:
        return None
    hint = f"mark must be a table {{{x} = value, {y} = value, label = \"...\"}}"
    if not isinstance(mark, dict):
        raise ValueError(f"{where}: {hint}, got {mark!r}")
    extra = sorted(set(mark) - {x, y, "label"})
    if extra:
        raise ValueError(f"{where}: mark.{extra[0]}: not the heatmap's x ({x}), y ({y}) or label")
    point = {}
    for k in (x, y):
        if k not in mark:
            raise ValueError(f"{where}: mark needs {k!r} ({hint})")
        v = _num(mark[k], f"{where}: mark.{k}")
        lo, hi = float(np.min(grid[k])), float(np.max(grid[k]))
        tol = 1e-9 * max(abs(lo), abs(hi))
        if not lo - tol <= v <= hi + tol:
            raise ValueError(f"{where}: mark.{k} = {v:g} is outside the grid ({lo:g} to {hi:g})")
        point[k] = float(v)
    label = mark.get("label", ", ".join(f"{k} = {point[k]:g}" for k in (x, y)))
    if not isinstance(label, str) or not label.strip():
        raise ValueError(f"{where}: mark.label must be a non-empty string, got {label!r}")
    return dict(x=point[x], y=point[y], label=label)


def _check_run_window(cfg: Config, fixed: dict, values: dict) -> None:
    """t_s >= T leaves no steady-state window (e_max = e_ss_rms = 0, a "perfect" run): every
    t_s that can occur (fixed, default, or the largest grid or sampled value) must be < T."""
    base = default_params(cfg.constraint, system=cfg.system, **fixed)
    t_s = float(np.max(values["t_s"])) if "t_s" in values else base.t_s
    try:
        check_run(cfg, base._replace(t_s=t_s))
    except ValueError as err:
        raise ValueError(f"spec: {err}") from None


def _warn_unused(cfg: Config, fixed: dict, grid: dict, random: Optional[dict]) -> list:
    """Parameters the controller ignores: an error on a grid axis (the same rollouts repeated),
    a warning for [fixed] and [random] entries."""
    ctrl = cfg.controller
    for name in unused_params(ctrl, grid):
        raise ValueError(f"[grid] {name}: not used by the {ctrl} controller (a grid axis over it "
                         "would repeat the same rollouts)")
    out = []
    for table, names in (("fixed", fixed), ("random", random["dists"] if random else {})):
        unused = unused_params(ctrl, names)
        if unused:
            out.append(f"[{table}] {', '.join(unused)} {'is' if len(unused) == 1 else 'are'} not used by "
                       f"the {ctrl} controller (set, but ignored)")
    return out


def parse_toml(text: str, *, source: str = "spec", T: Optional[float] = None,
               dt: Optional[float] = None, hardware: Optional[dict] = None, budget=None) -> Spec:
    """Parse and validate the TOML text of a sweep spec (see ``parse_spec``).

    Args:
      text: the TOML text (kept in Spec.text, so that it can be copied beside the results).
      source: what to call the text in messages (e.g. "spec 'path.toml'").
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{source} is not valid TOML: {err}") from None
    return parse_spec(data, T=T, dt=dt, text=text, hardware=hardware, budget=budget)


def _hardware_settings(sw: dict, hardware: Optional[dict]) -> dict:
    """The static hardware settings: HARDWARE_DEFAULTS, then [sweep], then ``hardware`` (flags)."""
    out = dict(HARDWARE_DEFAULTS)
    for k in HARDWARE_KEYS:
        if k in sw:
            v = sw[k]
            if k == "control_period":
                v = _num(v, "[sweep] control_period")
            elif k == "delay":
                v = _int(v, "[sweep] delay", lo=0)
            elif not isinstance(v, str):
                raise ValueError(f"[sweep] {k} must be a string, got {v!r}")
            out[k] = v
    for k, v in (hardware or {}).items():
        if k not in HARDWARE_KEYS:
            raise ValueError(f"unknown hardware setting {k!r}; known: {', '.join(HARDWARE_KEYS)}")
        if v is not None:
            out[k] = v
    return out


def _static_values(name, vals):
    """The values of a static [grid] axis, checked: control_period >= 0, delay whole numbers >= 0."""
    if np.any(vals < 0):
        raise ValueError(f"[grid] {name}: values must be >= 0, got {float(vals.min()):g}")
    if name == "delay" and np.any(vals != np.round(vals)):
        raise ValueError(f"[grid] delay: values must be whole numbers of control periods, got {vals.tolist()}")
    if len(np.unique(vals)) != len(vals):
        raise ValueError(f"[grid] {name}: repeated values")
    return vals


def _needs(fixed: dict, values: dict, trajectory, system=None) -> tuple:
    """(voltage_limit, sensor_noise): sim.with_hardware over every value a spec can take."""
    base = default_params(trajectory, system=system, **fixed)

    def all_of(name):
        return np.asarray(values[name], float) if name in values else np.array([float(getattr(base, name))])

    limit = bool(np.isfinite(all_of("U_max")).any())
    noise = bool((all_of("noise_q") > 0).any() or (all_of("noise_v") > 0).any())
    return limit, noise


def parse_spec(data: dict, *, T: Optional[float] = None, dt: Optional[float] = None,
               text: Optional[str] = None, hardware: Optional[dict] = None, budget=None) -> Spec:
    """Validate a sweep spec given as a dict of its tables.

    Args:
      data: {"sweep": {...}, "fixed": {...}, "grid": {...}, "random": {...}, "heatmap": [...]}.
      T, dt: override [sweep] T and dt (``ukjax reproduce`` uses them). Without either, dt is
        the trajectory's default (params.default_dt), as in ``ukjax simulate``.
      text: the TOML text the dict came from, if any (kept in Spec.text).
      hardware: {control_period, delay, saturation, anti_windup} overriding [sweep] (the
        command's flags; None values are ignored). A flag for a [grid] axis is an error.
      budget: optional callable(n_rollouts, n_axes) that raises ValueError when the sweep is too
        big; called before any array of the grid or the samples is built (the shell's
        memory and disk estimate). Beyond MAX_ROLLOUTS a spec is refused in any case.
    Returns:
      Spec; Spec.warnings lists what is valid but probably not meant (unused parameters).
    Raises:
      ValueError: one line naming the table and key (unknown table or name, empty list,
        num < 1, a grid axis the controller ignores, t_s >= T, ...).
    """
    if not isinstance(data, dict):
        raise ValueError(f"spec: expected a table of tables, got {type(data).__name__}")
    unknown = sorted(set(data) - set(TABLES))
    if unknown:
        raise ValueError(f"spec: unknown table [{unknown[0]}]; known: {', '.join(TABLES)}")
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        raise ValueError("spec: missing [sweep] table")
    extra = sorted(set(sw) - set(SWEEP_KEYS))
    if extra:
        raise ValueError(f"[sweep]: unknown key {extra[0]!r}; known: {', '.join(SWEEP_KEYS)}")
    cfg_kw = {k: sw[k] for k in ("trajectory", "controller", "gamma", "system", "law") if k in sw}
    for k, v in cfg_kw.items():
        if not isinstance(v, str):
            raise ValueError(f"[sweep] {k} must be a string, got {v!r}")
    hardware = dict(hardware or {})
    flag_system = hardware.pop("system", None)  # --system: the spec's system, or the one it runs
    if flag_system is not None:
        if "system" in cfg_kw and cfg_kw["system"] != flag_system:
            raise ValueError(f"--system {flag_system} conflicts with the spec's [sweep] system = {cfg_kw['system']!r}")
        cfg_kw["system"] = flag_system
    for k in ("T", "dt", "max_state"):
        if k in sw:
            cfg_kw[k] = _num(sw[k], f"[sweep] {k}")
    if T is not None:
        cfg_kw["T"] = float(T)
    if dt is not None:
        cfg_kw["dt"] = float(dt)
    cfg_kw.setdefault("dt", None)  # Config resolves params.default_dt(trajectory)
    hw = _hardware_settings(sw, hardware)
    cfg = Config(**cfg_kw, saturation=hw["saturation"], anti_windup=hw["anti_windup"])
    trajectory = cfg.constraint
    names = cfg.system.params._fields
    floats = float_metrics(cfg)

    fixed_t = data.get("fixed", {})
    grid_t = data.get("grid", {})
    rand_t = data.get("random")
    heat_t = data.get("heatmap", [])
    for name, t in (("fixed", fixed_t), ("grid", grid_t)):
        if not isinstance(t, dict):
            raise ValueError(f"spec: [{name}] must be a table")
    # the size first: nothing as big as the sweep is built before it is known to fit
    n_random = rand_t.get("n") if isinstance(rand_t, dict) else None
    n_random = n_random if isinstance(n_random, int) and not isinstance(n_random, bool) and n_random >= 1 else 1
    n_total = math.prod(_axis_len(v) for v in grid_t.values()) * n_random
    if n_total > MAX_ROLLOUTS:
        raise ValueError(f"spec: {float(n_total):.3g} rollouts is more than a sweep can hold (at most 2^40)")
    if budget is not None:
        budget(n_total, len(grid_t))
    fixed = {_param_name(k, "fixed", names): _num(v, f"[fixed] {k}") for k, v in fixed_t.items()}
    grid, log_axes = {}, []
    for k, v in grid_t.items():
        if k in STATIC_AXES:
            if k in sw:
                raise ValueError(f"spec: {k} is both a [sweep] setting and a [grid] axis")
            if (hardware or {}).get(k) is not None:
                raise ValueError(f"--{k.replace('_', '-')} conflicts with the spec's [grid] axis {k}")
        else:
            _param_name(k, "grid", names)
        if k in fixed:
            raise ValueError(f"spec: parameter {k!r} is both fixed and gridded")
        grid[k], is_log = _grid_axis(k, v)
        if k in STATIC_AXES:
            grid[k] = _static_values(k, grid[k])
            is_log = is_log and k == "control_period"
        if is_log:
            log_axes.append(k)
    static = tuple(k for k in STATIC_AXES if k in grid)
    if static:  # static axes first: each static value is a contiguous block of rows
        grid = {**{k: grid[k] for k in static}, **{k: v for k, v in grid.items() if k not in static}}
    random = None
    if rand_t is not None:
        if not isinstance(rand_t, dict):
            raise ValueError("spec: [random] must be a table")
        if "n" not in rand_t:
            raise ValueError("[random]: needs n (number of samples)")
        n = _int(rand_t["n"], "[random] n")
        seed = _int(rand_t.get("seed", 0), "[random] seed", lo=0, hi=SEED_MAX)
        dists = {}
        for k, v in rand_t.items():
            if k in ("n", "seed"):
                continue
            _param_name(k, "random", names)
            if k == "noise_seed":
                raise ValueError("[random] noise_seed: the seed is an integer; give it in [fixed] or as a [grid] axis")
            if k in fixed or k in grid:
                raise ValueError(f"spec: parameter {k!r} is both random and {'fixed' if k in fixed else 'gridded'}")
            dists[k] = _distribution(k, v)
        if not dists:
            raise ValueError("[random]: no parameter to sample")
        random = dict(n=n, seed=seed, dists=dists)
    if not grid and random is None:
        raise ValueError("spec: [grid] needs at least one parameter (or give a [random] table)")
    params_grid = {k: v for k, v in grid.items() if k not in static}
    warnings = _warn_unused(cfg, fixed, params_grid, random)
    samples = sample_random(random) if random else {}
    _check_values(trajectory, fixed, params_grid, samples, cfg.system)
    limit, noise = _needs(fixed, dict(params_grid, **samples), trajectory, cfg.system)
    configs = []
    for combo in itertools.product(*(grid[k] for k in static)):
        kw = {"control_period": hw["control_period"], "delay": hw["delay"]}
        kw.update({k: (int(v) if k == "delay" else float(v)) for k, v in zip(static, combo)})
        where = ", ".join(f"{k} = {v:g}" for k, v in zip(static, combo))
        try:
            if kw["control_period"] > 0 or kw["delay"] or limit or noise:
                c = dataclasses.replace(cfg, **kw, voltage_limit=limit, sensor_noise=noise)
            else:
                c = cfg
        except ValueError as err:
            raise ValueError(f"spec: {err}" + (f" (at [grid] {where})" if where else "")) from None
        _check_run_window(c, fixed, dict(params_grid, **samples))
        configs.append(c)
    cfg = configs[0]
    if isinstance(heat_t, dict):
        heat_t = [heat_t]
    if not isinstance(heat_t, list):
        raise ValueError("spec: [[heatmap]] must be an array of tables")
    heatmaps = tuple(_heatmap(i, h, grid, floats) for i, h in enumerate(heat_t))
    names = [h["name"] for h in heatmaps]
    if len(set(names)) != len(names):
        raise ValueError("spec: two heatmaps have the same name")
    resolved = {
        "sweep": {"trajectory": cfg.trajectory_name,
                  "controller": cfg.controller, "gamma": cfg.gamma,
                  # another system's or law's sweeps say so (the omni robot's keep their fingerprints)
                  **({"system": cfg.system.name} if cfg.system.name != "omni" else {}),
                  **({"law": cfg.law} if cfg.law != "eq29" else {}),
                  "T": cfg.T, "dt": cfg.dt,
                  "max_state": cfg.max_state, "n_steps": cfg.n_steps,
                  **{k: v for k, v in hw.items() if k not in static},
                  "voltage_limit": limit, "sensor_noise": noise},
        "fixed": fixed,
        "grid": {k: v.tolist() for k, v in grid.items()},
        "log_axes": list(log_axes),
        "random": None if random is None else {"n": random["n"], "seed": random["seed"],
                                               "dists": {k: list(v) for k, v in random["dists"].items()}},
        "heatmap": [dict(h, at={k: float(grid[k][i]) for k, i in h["at"].items()}) for h in heatmaps],
    }
    return Spec(cfg, fixed, grid, tuple(log_axes), random, heatmaps, resolved, text, tuple(warnings),
                static, tuple(configs) if static else ())


# ---------------------------------------------------------------- rows of the flattened sweep

def row_values(spec: Spec, start: int, stop: int, samples: Optional[dict] = None) -> np.ndarray:
    """Parameter values of rollouts [start, stop): (stop - start, len(spec.swept)), float64."""
    return values_at(spec, np.arange(start, stop, dtype=np.int64), samples)


def values_at(spec: Spec, rows, samples: Optional[dict] = None) -> np.ndarray:
    """Parameter values of the rollouts ``rows`` (global row indices, any order):
    (len(rows), len(spec.swept)), float64, as ``row_values``."""
    idx = np.unravel_index(np.asarray(rows, dtype=np.int64), spec.shape)
    cols = [spec.grid[k][i] for k, i in zip(spec.grid, idx) if k not in spec.static]
    if spec.random:
        samples = sample_random(spec.random) if samples is None else samples
        cols += [samples[k][idx[-1]] for k in spec.random["dists"]]
    return np.stack(cols, axis=1).astype(np.float64)



def base_params(spec: Spec):
    """Params for the fields that are not swept: project defaults for the trajectory + [fixed]."""
    return default_params(spec.cfg.constraint, system=spec.cfg.system, **spec.fixed)


def even_chunk(n: int, chunk: Optional[int], n_devices: int, default: int) -> int:
    """Rollouts per device per chunk: as many chunks as ``chunk`` (default ``default``) needs,
    then evened out so the last one is not mostly padding (2304 rollouts on 2 devices with
    chunk 1024: 2 chunks of 576 per device, not 1024 + 128).

    Raises:
      ValueError: chunk < 1.
    """
    want = default if chunk is None else chunk
    if isinstance(want, bool) or not isinstance(want, (int, np.integer)) or want < 1:
        raise ValueError(f"chunk must be an integer >= 1, got {want!r}")
    return math.ceil(n / (math.ceil(n / (want * n_devices)) * n_devices))


def dtype_name() -> str:
    """The float type rollouts run in ('float64' or 'float32', from JAX's x64 setting)."""
    import jax.numpy as jnp
    return str(jnp.dtype(jnp.result_type(float)))


def fingerprint(spec: Spec, sensitivity: bool, dtype: Optional[str] = None) -> str:
    """Identity of a sweep's results: the resolved spec (heatmaps aside), precision, sensitivity.
    Hardware settings at their defaults are left out (sweeps made before issue 10 resume)."""
    key = {k: v for k, v in spec.resolved.items() if k != "heatmap"}
    sw = dict(key["sweep"])
    for k, default in dict(HARDWARE_DEFAULTS, voltage_limit=False, sensor_noise=False).items():
        if k in sw and sw[k] == default:
            del sw[k]
    key["sweep"] = sw
    key.update(dtype=dtype or dtype_name(), sensitivity=bool(sensitivity))
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


# ---------------------------------------------------------------- results

def shape_results(spec: Spec, flat: dict, samples: Optional[dict] = None) -> dict:
    """The results.npz arrays: grid axes, sample index and sampled values, 'axes', and every
    output of ``flat`` ({name: (spec.n,) array} in row order) reshaped to spec.shape."""
    arrays = {k: np.asarray(v) for k, v in spec.grid.items()}
    if spec.random:
        arrays["sample"] = np.arange(spec.random["n"])
        samples = sample_random(spec.random) if samples is None else samples
        arrays.update({k: samples[k] for k in spec.random["dists"]})
    arrays["axes"] = np.array(spec.axes)
    for k, v in flat.items():
        arrays[k] = np.asarray(v).reshape(spec.shape)
    return arrays


def output_names(arrays: dict) -> list:
    """The per-rollout output arrays of a results dict: metrics, objective, the flags (diverged,
    chattering), sensitivities."""
    names = [k for k in FLOAT_METRICS + FLAGS if k in arrays]
    # another system's per-input and per-error metrics (U_R_rms, e_s_rms, ...) after the shared ones
    names += [k for k in arrays if k not in names and re.fullmatch(r"[Ue]_\w+_rms", k)]
    return names + sorted(k for k in arrays if k.startswith("d_"))


def table_columns(spec: Spec, arrays: dict) -> list:
    """Column names of the tidy table (results.csv): grid axes, sample and sampled values, outputs."""
    params = list(spec.grid) + (["sample"] + list(spec.random["dists"]) if spec.random else [])
    return params + output_names(arrays)


def table_rows(spec: Spec, arrays: dict, start: int, stop: int) -> np.ndarray:
    """Rows [start, stop) of the tidy table, one per rollout, columns as ``table_columns``."""
    idx = np.unravel_index(np.arange(start, stop), spec.shape)
    cols = [spec.grid[k][i] for k, i in zip(spec.grid, idx)]
    if spec.random:
        cols.append(idx[-1])
        cols += [arrays[k][idx[-1]] for k in spec.random["dists"]]
    cols += [arrays[k].reshape(-1)[start:stop].astype(float) for k in output_names(arrays)]
    return np.stack(cols, axis=1)


# ---------------------------------------------------------------- heatmaps (data; plots.py draws)

def _arrange(spec: Spec, arr, x: str, y: str, at: dict = None) -> np.ndarray:
    """``arr`` (shaped like the results) sliced at ``at`` ({axis: index}) and laid out as
    (len(y), len(x), the rest): the rollouts of each heatmap cell along the last axis."""
    at = at or {}
    axes = list(spec.axes)
    arr = np.asarray(arr)[tuple(at[a] if a in at else slice(None) for a in axes)]
    kept = [a for a in axes if a not in at]
    order = [kept.index(y), kept.index(x)] + [i for i, a in enumerate(kept) if a not in (x, y)]
    return np.transpose(arr, order).reshape(len(spec.grid[y]), len(spec.grid[x]), -1)


def _reduce_last(vals, div, reduce: str) -> np.ndarray:
    """min, mean or max over the last axis of the values whose rollout did not diverge and that
    are finite; NaN where none is left."""
    vals = np.asarray(vals, dtype=float)
    good = ~np.asarray(div, dtype=bool) & np.isfinite(vals)
    n_good = good.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        if reduce == "mean":
            out = np.where(good, vals, 0.0).sum(axis=-1) / n_good
        elif reduce == "min":
            out = np.where(good, vals, np.inf).min(axis=-1)
        else:
            out = np.where(good, vals, -np.inf).max(axis=-1)
    return np.where(n_good > 0, out, np.nan)


def reduce_map(spec: Spec, arrays: dict, name: str, x: str, y: str, reduce: str = "mean", at: dict = None):
    """A 2-D map (len(y), len(x)) of output ``name``, diverged rollouts excluded.

    The axes other than x and y are fixed at ``at`` ({axis: index}) or reduced with min, mean or
    max over the rollouts that did not diverge. Returns (values, n_diverged, n_total) per cell;
    a cell whose rollouts all diverged has value NaN and n_diverged == n_total (plots mark it).
    """
    vals = _arrange(spec, np.asarray(arrays[name], dtype=float), x, y, at)
    div = _arrange(spec, np.asarray(arrays["diverged"], dtype=bool), x, y, at)
    return _reduce_last(vals, div, reduce), div.sum(axis=-1), np.full(vals.shape[:2], vals.shape[-1])


#: mathtext symbols of the grid parameters (axis labels): a name that is its symbol's spelling
#: (k_a) shows the symbol alone, another (eps) the name and the symbol
def unit_of(name, default=None):
    """The unit of a parameter or metric (UNITS; another system's fields and per-input or
    per-error metrics from its System), else ``default``."""
    if name in UNITS:
        return UNITS[name]
    from . import system as S
    for sys_ in S.SYSTEMS.values():
        if name in sys_.info:
            return sys_.info[name][0]
        if name in tuple(f"U_{i}_rms" for i in sys_.inputs):
            return sys_.input_unit
    if re.fullmatch(r"e_\w+_rms", name):
        return "m"
    return default


SYMBOLS = {"k_a": "$k_a$", "k_b": "$k_b$", "k_c": "$k_c$", "t_s": "$t_s$", "Kp": "$K_p$", "Ki": "$K_i$",
           "Kd": "$K_d$", "eps": r"$\varepsilon$", "lam": r"$\lambda$", "Omega": r"$\Omega$",
           "alpha0": r"$\tilde\alpha_0$", "U_max": r"$U_{\max}$", "control_period": "$T_c$",
           "dm": r"$\Delta m$", "dT1": r"$\Delta T_1$", "dT2": r"$\Delta T_2$", "T1": "$T_1$", "T2": "$T_2$",
           "x0": "$x_0$", "y0": "$y_0$", "theta0": r"$\theta_0$"}


def label_of(name: str) -> str:
    """Axis label: the name (its mathtext symbol, SYMBOLS) and its unit."""
    u = unit_of(name)
    sym = SYMBOLS.get(name)
    if sym is None:
        shown = name
    elif sym.strip("$").replace("{", "").replace("}", "").replace("\\", "") == name:
        shown = sym
    else:
        shown = f"{name} ({sym})"
    return f"{shown} [{u}]" if u else shown


def mask_map(spec: Spec, arrays: dict, h: dict):
    """The cells a heatmap's mask hides (len(y), len(x)) bool, or None without a mask.

    The mask's metric is reduced as the panel is (h's reduce over the other axes, or h's at),
    then compared: a cell is masked where ``metric OP value`` holds, and where the metric has no
    value (every rollout of the cell diverged).
    """
    if not h.get("mask"):
        return None
    metric, op, value = h["mask"]
    vals, _, _ = reduce_map(spec, arrays, metric, h["x"], h["y"], h["reduce"], h["at"])
    with np.errstate(invalid="ignore"):
        return np.asarray(MASK_OPS[op](vals, value) | np.isnan(vals), bool)


def best_cell(values, masked, how: str):
    """(row, column) of the smallest (how 'min') or largest ('max') finite value among the cells
    not masked, or None when no such cell is left."""
    v = np.asarray(values, float)
    ok = np.isfinite(v) & (True if masked is None else ~np.asarray(masked, bool))
    if not ok.any():
        return None
    flat = np.where(ok, v, np.inf if how == "min" else -np.inf)
    k = int(np.argmin(flat) if how == "min" else np.argmax(flat))
    return tuple(int(i) for i in np.unravel_index(k, v.shape))


def mask_text(h: dict) -> str:
    """The mask as a reader sees it: 'U_peak > 24 V' (the number in the metric's unit)."""
    metric, op, value = h["mask"]
    unit = unit_of(metric, "-")
    return f"{metric} {op} {value:g}" + ("" if unit == "-" else f" {unit}")


def flag_map(spec: Spec, arrays: dict, h: dict):
    """The flagged cells of heatmap h: (flagged (len(y), len(x)) bool, text).

    A cell is flagged when any of its rollouts (after h's ``at`` slice) raised a flag of
    FLAGGED (chattering, lost) or diverged (a diverged rollout is lost, metrics.py), unless all
    of them diverged (no value; such a cell has its own mark). ``text`` names what the flagged
    cells hold ("chattering", "lost" (without diverging), "diverged", joined by " or "; None
    when no cell is flagged).
    """
    div = _arrange(spec, np.asarray(arrays["diverged"], dtype=bool), h["x"], h["y"], h["at"])
    per = {f: _arrange(spec, np.asarray(arrays[f], dtype=bool), h["x"], h["y"], h["at"]) & ~div
           for f in FLAGGED if f in arrays}
    per["diverged"] = div
    kinds = {f: v.any(axis=-1) for f, v in per.items()}
    flagged = ~div.all(axis=-1) & np.logical_or.reduce(list(kinds.values()))
    met = [f for f in FLAGGED + ("diverged",) if f in kinds and np.any(kinds[f] & flagged)]
    return flagged, (" or ".join(met) if met else None)


def heatmap_panels(spec: Spec, arrays: dict, h: dict, names: list, check: Optional[dict] = None) -> list:
    """Inputs for plots.sweep_heatmaps: one dict per panel.

    Each: values, n_diverged, n_total (reduce_map), label (colourbar), name, unit, title, signed
    (a derivative), log_colour (True: log colour scale whenever the values are > 0, the
    LOG_COLOUR_METRICS; None: follow the data), masked (mask_map or the flagged cells, flag_map,
    or both; None when neither hides a cell), mask (its text: "U_peak > 24 V; chattering or
    lost"), flagged (flag_map's cells), best ((row, column) of the best cell the mask and the
    flags leave, on the heatmap's own metric only, or None) with how, and mark ({x, y, label}
    or None). The flagged cells keep their values (hatched only).

    check: the heatmap's dt/2 record (dt_check_record); when it moved (more than DT_CHECK_TOL)
    the title of the heatmap's own metric says so (dt_check_text).
    """
    masked = mask_map(spec, arrays, h)
    texts = [mask_text(h)] if h.get("mask") else []
    flagged, flag_text = flag_map(spec, arrays, h)
    if flagged.any():
        masked = flagged if masked is None else masked | flagged
        texts.append(flag_text)
    panels = []
    for name in names:
        vals, ndiv, ntot = reduce_map(spec, arrays, name, h["x"], h["y"], h["reduce"], h["at"])
        if name.startswith("d_"):
            metric, _, param = name[2:].partition("_d_")
            m_u, p_u = unit_of(metric, "-"), unit_of(param, "-")
            label, unit = f"d {metric} / d {param} [{m_u} / {p_u}]", None
            title = f"d {metric} / d {param}"
        else:
            label, unit = label_of(name), unit_of(name)
            title = f"{name}: {METRIC_TEXT[name]}" if name in METRIC_TEXT else name
        how = h.get("best") if name == h["metric"] else None
        best = best_cell(vals, masked, how) if how else None
        moved = dt_check_text(check) if check and how and best is not None \
            and tuple(check.get("index") or ()) == best else None
        if moved:
            title += "\n" + moved
        panels.append(dict(values=vals, n_diverged=ndiv, n_total=ntot, label=label, signed=name.startswith("d_"),
                           name=name, unit=unit, title=title,
                           log_colour=True if name in LOG_COLOUR_METRICS else None,
                           masked=masked, mask="; ".join(texts) if texts else None, flagged=flagged,
                           best=best, how=how, mark=h.get("mark")))
    return panels


# ---------------------------------------------------------------- the dt/2 check of the best cells

def cell_rows(spec: Spec, h: dict, cell) -> np.ndarray:
    """Global row indices of the rollouts of heatmap h's cell (row, column) = (y index, x
    index), after h's ``at`` slice, in the order its reduction sees them (reduce_map)."""
    i, j = cell
    lists = [np.array([i]) if a == h["y"] else np.array([j]) if a == h["x"]
             else np.array([h["at"][a]]) if a in h["at"] else np.arange(n)
             for a, n in zip(spec.axes, spec.shape)]
    return np.ravel_multi_index(np.meshgrid(*lists, indexing="ij"), spec.shape).reshape(-1).astype(np.int64)


def cell_value(values, diverged, reduce: str) -> float:
    """One cell's value from its rollouts' values and diverged flags, as reduce_map reduces."""
    v = np.asarray(values, dtype=float).reshape(1, -1)
    return float(_reduce_last(v, np.asarray(diverged, dtype=bool).reshape(1, -1), reduce)[0])


def half_step(cfg: Config) -> Config:
    """``cfg`` with the step halved: dt = step / 2, so that n_steps doubles exactly and a control
    period (a whole multiple of the step) stays one. Raises ValueError when Config refuses it."""
    return dataclasses.replace(cfg, dt=cfg.step / 2)


def _json_float(v):
    v = float(v)
    return v if math.isfinite(v) else None


def dt_check_plan(spec: Spec, arrays: dict) -> list:
    """What the dt/2 check re-runs: one JSON-able dict per [[heatmap]] with best = min|max.

    Each: heatmap (name), metric, best, reduce, at ({axis: value}), and either cell ({x: value,
    y: value}), index ([row, column] of the star), rows (the cell's global row indices,
    cell_rows), n_rollouts, dt (the sweep's step), value_dt (the cell's value, cell_value); or
    cell None and skipped (why: no cell left by the mask and the flags).
    """
    plans = []
    for h in spec.heatmaps:
        if not h.get("best"):
            continue
        metric = h["metric"]
        (p,) = heatmap_panels(spec, arrays, h, [metric])
        rec = dict(heatmap=h["name"], metric=metric, best=h["best"], reduce=h["reduce"],
                   at={a: float(spec.grid[a][k]) for a, k in h["at"].items()})
        if p["best"] is None:
            plans.append(dict(rec, cell=None, skipped="no cell left by the mask and the flags"))
            continue
        i, j = p["best"]
        rows = cell_rows(spec, h, (i, j))
        value = cell_value(np.asarray(arrays[metric]).reshape(-1)[rows],
                           np.asarray(arrays["diverged"]).reshape(-1)[rows], h["reduce"])
        group = sorted({int(r) // spec.group_size for r in rows})
        plans.append(dict(rec, cell={h["x"]: float(spec.grid[h["x"]][j]), h["y"]: float(spec.grid[h["y"]][i])},
                          index=[i, j], rows=[int(r) for r in rows], n_rollouts=int(rows.size),
                          dt=float(spec.groups[group[0]].step), value_dt=_json_float(value)))
    return plans


def dt_check_record(plan: dict, outputs: Optional[dict] = None, dt_half: Optional[float] = None,
                    skipped: Optional[str] = None) -> dict:
    """A dt/2 check as meta.json keeps it: the plan (dt_check_plan) without its rows, with
    dt_half, value_dt2 (the cell's value from the rollouts re-run at dt/2: ``outputs``,
    {name: (n_rollouts,) array} in the plan's row order), rel_change = |value_dt2 - value_dt| /
    |value_dt| (None where undefined: a value of 0 at dt that moved, or no value), moved (more
    than DT_CHECK_TOL, or undefined), and the re-run's n_diverged, n_lost, n_chattering; or
    skipped (why) when the re-run could not be made."""
    rec = {k: v for k, v in plan.items() if k != "rows"}
    if plan.get("cell") is None or skipped is not None or outputs is None:
        if skipped is not None:
            rec["skipped"] = skipped
        return rec
    v1 = plan["value_dt"]
    v2 = cell_value(outputs[plan["metric"]], outputs["diverged"], plan["reduce"])
    if v1 is None or not math.isfinite(v2):
        rel = None
    elif v1 == 0:
        rel = 0.0 if v2 == 0 else None
    else:
        rel = abs(v2 - v1) / abs(v1)
    rec.update(dt_half=None if dt_half is None else float(dt_half), value_dt2=_json_float(v2),
               rel_change=rel, moved=bool(rel is None or rel > DT_CHECK_TOL),
               **{f"n_{f}": int(np.count_nonzero(outputs[f])) for f in ("diverged", "lost", "chattering")
                  if f in outputs})
    return rec


def dt_check_text(rec: Optional[dict]) -> Optional[str]:
    """The title line of a best cell whose metric moved at dt/2 ("best cell: e_ss_rms moves
    3.2% at dt/2"), or None when it did not move (or was not checked)."""
    if not rec or not rec.get("moved"):
        return None
    m, rel = rec["metric"], rec.get("rel_change")
    if rel is not None:
        return f"best cell: {m} moves {100 * rel:.1f}% at dt/2"
    if rec.get("value_dt2") is None:
        return f"best cell: {m} has no value at dt/2 (every rollout diverged)"
    return f"best cell: {m} moves from {rec['value_dt']:.3g} to {rec['value_dt2']:.3g} at dt/2"


def heatmap_title(spec: Spec, h: dict) -> str:
    """Title line: trajectory, controller, T, and how the other axes were fixed or reduced."""
    others = [a for a in spec.axes if a not in (h["x"], h["y"])]
    parts = [f"{a} = {spec.grid[a][i]:.4g}" for a, i in h["at"].items()]
    rest = [a for a in others if a not in h["at"]]
    if rest:
        parts.append(f"{h['reduce']} over {', '.join(rest)}")
    traj = spec.resolved["sweep"]["trajectory"]
    head = f"{traj}, {spec.cfg.controller.upper()}, T = {spec.cfg.T:g} s"
    return head + ("; " + "; ".join(parts) if parts else "")



def heatmap_axes(spec: Spec, x: str, y: str) -> dict:
    """Axis arguments of plots.sweep_heatmaps for grid axes x and y: values, labels, log scales."""
    return dict(x=spec.grid[x], y=spec.grid[y], xlabel=label_of(x), ylabel=label_of(y),
                xlog=x in spec.log_axes, ylog=y in spec.log_axes)


def sensitivity_params(spec: Spec) -> tuple:
    """The grid parameters --sensitivity differentiates with respect to (static axes aside)."""
    return tuple(k for k in spec.grid if k not in spec.static)


def heatmap_outputs(spec: Spec, h: dict, sensitivity: bool = False) -> list:
    """(file stem, [output name]) of each figure a [[heatmap]] gives: the metric, and with
    sensitivities one per grid parameter (d metric / d parameter)."""
    out = [(h["name"], [h["metric"]])]
    if sensitivity:
        out += [(f"{h['name']}_d_{p}", [f"d_{h['metric']}_d_{p}"]) for p in sensitivity_params(spec)]
    return out
