"""Flag resolution shared by the commands: defaults, then the gains file, then --set (later wins).

The core does the resolution and validation (params.default_params, params.gains_from_mapping);
this module only reads the file and words the messages for the command line.
"""
from __future__ import annotations

import json
import math
import os

from .. import params as P
from .. import system as S
from .. import specs
from ..metrics import LOST_FRACTION
from . import messages

DEFAULT_CONTROLLER = "arc"


def parse_sets(items, repeated=None) -> dict:
    """``["NAME=VALUE", ...]`` -> {name: float}; a repeated name keeps the last value.

    repeated: a list that receives the names given more than once (the caller warns, after
    validation: bad input gives one error line and no warning before it).
    """
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set expects NAME=VALUE, got {item!r}")
        name, value = item.split("=", 1)
        name = name.strip()
        if not name:
            raise ValueError(f"--set expects NAME=VALUE, got {item!r} (no name)")
        if name in out and repeated is not None and name not in repeated:
            repeated.append(name)
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"--set {name}: {value!r} is not a number") from None
    return out


def _no_duplicates(source, duplicates):
    def hook(pairs):
        seen = {}
        for k, v in pairs:
            if k in seen and duplicates is not None:
                duplicates.append(k)
            seen[k] = v
        return seen
    return hook


def _read_json(path: str, duplicates=None):
    """Parse a gains file (a path, or the name of a shipped one: circle_arc_24V_tc5ms).
    duplicates: a list that receives keys given twice in one object."""
    if not os.path.exists(path):
        path = specs.shipped_or_path(path, specs.gains_file, ("gains", "ukjax/gains"))
    try:
        with open(path, "rb") as f:
            raw = f.read()
        text = raw.decode("utf-8")
    except OSError as err:
        raise ValueError(f"cannot read gains file {path!r}: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise ValueError(f"gains file {path!r} is not UTF-8 text") from None
    try:
        data = json.loads(text, object_pairs_hook=_no_duplicates(path, duplicates))
    except json.JSONDecodeError as err:
        raise ValueError(f"gains file {path!r} is not valid JSON: {err.msg} (line {err.lineno})") from None
    except ValueError as err:  # Python's limit on the digits of an integer (4300)
        if "digits" in str(err):
            raise ValueError(f"gains file {path!r}: an integer has too many digits to be a parameter value") from None
        raise ValueError(f"gains file {path!r}: {str(err).splitlines()[0]}") from None
    except RecursionError:
        raise ValueError(f"gains file {path!r} is nested too deeply") from None
    return data


def _check_path(path) -> None:
    """A --gains value that names no file at all: one line naming the flag."""
    if not str(path).strip():
        raise ValueError("--gains must name a gains file, got an empty name")
    if "\x00" in str(path):
        raise ValueError(f"--gains {str(path)!r}: a file name cannot hold a NUL character")


def read_gains(path: str, duplicates=None, names=None) -> tuple:
    """Read a gains file (JSON). Returns (controller or None, {name: float}).

    duplicates: a list that receives the keys given twice (warned by the caller after validation).
    names: the parameter names of the run's system (default: the omni robot's).
    """
    _check_path(path)
    data = _read_json(path, duplicates)
    if isinstance(data, dict) and not isinstance(data.get("controller", ""), (str, type(None))):
        raise ValueError(f"gains file {path!r}: 'controller' must be a string, got "
                         f"{type(data['controller']).__name__}")
    return P.gains_from_mapping(data, f"gains file {path!r}", names)


#: Hardware settings (static Config fields) with their defaults; a gains file may carry them
#: under "hardware" (what it was tuned under), flags override the file.
HARDWARE_DEFAULTS = {"control_period": 0.0, "delay": 0, "saturation": "hard", "anti_windup": "none"}


#: the words of the hardware settings a gains file may carry
_HW_CHOICES = {"saturation": ("hard", "smooth"), "anti_windup": ("none", "freeze")}


def _check_file_hardware(gains: str, hw: dict) -> None:
    """A gains file's "hardware" values, checked where the file can be named (the run's Config
    checks them again, with the flags)."""
    where = f"gains file {gains!r}: hardware"
    v = hw.get("control_period", 0.0)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ValueError(f"{where} control_period must be a finite number of seconds >= 0, got {v!r}")
    v = hw.get("delay", 0)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or v != int(v):
        raise ValueError(f"{where} delay must be a whole number of control periods >= 0, got {v!r}")
    for k, known in _HW_CHOICES.items():
        if k in hw and hw[k] not in known:
            raise ValueError(f"{where} {k} must be one of {', '.join(known)}, got {hw[k]!r}")


def resolve_hardware(gains=None, **flags) -> dict:
    """Config keywords for the hardware stages: the flag if given, else the gains file's
    "hardware" entry, else HARDWARE_DEFAULTS. ``flags``: control_period, delay, saturation,
    anti_windup (None when not given); unknown keys are ignored."""
    from_file = {}
    if gains:
        data = _read_json(gains)
        hw = data.get("hardware") if isinstance(data, dict) else None
        if hw is not None:
            if not isinstance(hw, dict):
                raise ValueError(f"gains file {gains!r}: 'hardware' must be an object")
            unknown = sorted(set(hw) - set(HARDWARE_DEFAULTS))
            if unknown:
                raise ValueError(f"gains file {gains!r}: unknown hardware setting {unknown[0]!r}")
            _check_file_hardware(gains, hw)
            from_file = hw
    out = {}
    for k, default in HARDWARE_DEFAULTS.items():
        v = flags.get(k)
        out[k] = v if v is not None else from_file.get(k, default)
    if isinstance(out["delay"], float) and out["delay"] == int(out["delay"]):
        out["delay"] = int(out["delay"])
    if isinstance(out["control_period"], int) and not isinstance(out["control_period"], bool):
        out["control_period"] = float(out["control_period"])
    return out


def resolve_system(system, trajectory, gains=None) -> tuple:
    """(system name, trajectory name): --system if given, else the gains file's "system", else
    omni; --trajectory if given, else the gains file's for that system, else the system's first.
    A gains file of another system than --system is an error."""
    if gains is not None:
        _check_path(gains)
    data = _read_json(gains) if gains else {}
    from_file = data.get("system") if isinstance(data, dict) else None
    if from_file is not None and not isinstance(from_file, str):
        raise ValueError(f"gains file {gains!r}: 'system' must be a string, got {type(from_file).__name__}")
    if from_file is not None and from_file not in S.names():
        raise ValueError(f"gains file {gains!r}: unknown system {from_file!r}; known: {', '.join(S.names())}")
    if system is not None and from_file is not None and system != from_file:
        raise ValueError(f"gains file {gains!r} is for system {from_file!r}, but --system is {system!r}")
    name = system or from_file or "omni"
    if trajectory is None:
        t_file = data.get("trajectory") if isinstance(data, dict) and from_file else None
        trajectory = t_file if isinstance(t_file, str) else S.get(name).default_trajectory
    return name, trajectory


def resolve_controller(controller, gains_controller, gains_path=None) -> str:
    """--controller if given, else the gains file's controller, else arc; a conflict is an error."""
    if controller is not None and gains_controller is not None and controller != gains_controller:
        raise ValueError(f"gains file {gains_path!r} is for controller {gains_controller!r}, "
                         f"but --controller is {controller!r}")
    return controller or gains_controller or DEFAULT_CONTROLLER


def resolve_run(cmd: str, trajectory: str, controller, gains, sets, warn_unused: bool = True,
                warnings: list | None = None, system=None, law: str | None = None):
    """Resolve a command's parameters. Returns (controller, Params).

    Args:
      cmd: the command name, for messages.
      trajectory: trajectory name; controller: --controller or None (then the gains file's, or arc).
      gains: gains file path or None; sets: the --set items.
      warn_unused: warn (after validation) about parameters the controller ignores.
      warnings: a list that receives the warnings instead of printing them, for a command that
        checks more before it may warn (bad input: one error line, no warning before it).
      system: the system's name (None: the omni robot); the parameters are of its type.
      law: ARC's adaptive law, to warn about the gains of another law set but ignored.
    """
    def warn(msg):
        warnings.append(msg) if warnings is not None else messages.warn(cmd, msg)

    dup_keys, repeated = [], []
    if gains is not None:
        _check_path(gains)
    names = P.param_names(S.get(system or "omni").params)
    gains_controller, overrides = read_gains(gains, dup_keys, names) if gains else (None, {})
    ctrl = resolve_controller(controller, gains_controller, gains)
    sets_ = parse_sets(sets, repeated)
    if gains:  # a bad value of the file's (that --set does not replace) is the file's: name it
        try:
            P.default_params(trajectory, system=system, **{k: v for k, v in overrides.items() if k not in sets_})
        except ValueError as err:
            raise ValueError(f"gains file {gains!r}: {messages.one_line(err)}") from None
    overrides.update(sets_)
    p = P.default_params(trajectory, system=system, **overrides)
    # warnings after validation (bad input: one error line, no warning before it)
    if dup_keys:
        warn(f"gains file {gains!r} gives {', '.join(sorted(set(dup_keys)))} more than once; "
                           "the last value is used")
    for name in repeated:
        warn(f"--set {name} given more than once; the last value ({overrides[name]:g}) is used")
    if warn_unused:
        unused = P.unused_params(ctrl, overrides)
        if law is not None and ctrl == "arc":
            from .. import control
            unused += tuple(n for n in P.LAW_GAINS if n in overrides and n not in control.LAW_GAINS.get(law, ()))
        if unused:
            warn(f"{', '.join(unused)} {'is' if len(unused) == 1 else 'are'} not used by "
                               f"the {ctrl} controller (set, but ignored)")
    return ctrl, p


#: tune warns, when the run has no voltage limit, about gains whose wheel voltage peaks above this [V]
UNLIMITED_PEAK_WARN_V = 100.0


def lost_message(metrics: dict, cfg, p) -> str | None:
    """The one warning line for a run that left its path (metrics 'lost'), naming the likely
    cause, or None when the run is not lost."""
    if not metrics.get("lost"):
        return None
    what = (f"the run left the path (e_max {metrics.get('e_max', float('nan')):.3g} m after t_s, more than "
            f"{LOST_FRACTION:g} of the path's size)")
    if metrics.get("diverged"):
        return f"{what}: it diverged; try smaller gains or a smaller --dt"
    limited = math.isfinite(float(p.U_max))
    if limited and cfg.anti_windup == "none":
        return (f"{what}: likely integrator wind-up at the voltage limit U_max = {float(p.U_max):g} V; "
                "try --anti-windup freeze")
    if limited:
        return (f"{what}: likely the voltage limit U_max = {float(p.U_max):g} V is too low for this path "
                f"and these gains (sat_frac {metrics.get('sat_frac', float('nan')):.2g}); raise U_max or lower the gains")
    return f"{what}: the gains do not hold the path; try other gains"
