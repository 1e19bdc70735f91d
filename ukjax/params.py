"""Parameters: everything a user may set, sweep, vmap or differentiate, as one flat NamedTuple
per system, resolved and validated.

The types and their data (the omni robot's ``Params``, units, the shared groups by owner,
``make_params``) are in paramtypes.py and re-exported here. Defaults follow the project's reading
of the paper (docs/model.md: the model, the reading notes and errata). The names are the ones accepted by
``ukjax simulate --set NAME=VALUE``, gains files and sweep specs.
"""
from __future__ import annotations

import math

from . import control
from . import system as S
from .paramtypes import (  # noqa: F401  (re-exported)
    ARC_GAINS, CONTROLLER_PARAMS, LAW_GAINS, DEFAULT_DT, FALLBACK_DT, HARDWARE, INITIAL_STATE, MAY_BE_INF,
    METRIC_PARAMS, NON_NEGATIVE, OMNI_PLANT, OMNI_START, PARAM_INFO, PARAM_NAMES, PID_GAINS,
    POSITIVE, SHARED, Params, make_params)


def param_names(p_or_type=Params) -> tuple:
    """The field names of a parameter type (or of an instance of one)."""
    return (p_or_type if isinstance(p_or_type, type) else type(p_or_type))._fields


def param_info(system=None) -> dict:
    """{field: (unit, description)} of a system's parameter type (default: the omni robot)."""
    sys_ = S.get(system or "omni")
    shared = {f: PARAM_INFO[f] for f in SHARED}
    return {f: (sys_.info.get(f) or shared[f]) for f in sys_.params._fields}


def default_dt(trajectory: str, system=None) -> float:
    """The default RK4 step of a trajectory [s] (the system's DEFAULT_DT; FALLBACK_DT otherwise)."""
    if system is None or system == "omni":
        return DEFAULT_DT.get(trajectory, FALLBACK_DT)
    return S.get(system).default_dt.get(trajectory, FALLBACK_DT)


def unused_params(controller: str, names) -> tuple:
    """The names among ``names`` that ``controller`` never reads (the other controllers' gains)."""
    regs = control.CONTROLLERS
    own = set(regs[controller].gains) if controller in regs else set()
    ignored = {n for c, spec in regs.items() if c != controller for n in spec.gains} - own
    return tuple(n for n in names if n in ignored)


def initial_state_defaults(trajectory, system=None) -> dict:
    """Default start of a trajectory (a name or a trajectory.Constraint) for a system.

    The shipped trajectories start where the paper starts them (INITIAL_STATE: the circle and
    the square with their initial offset). A user-registered path starts on the path at t = 0,
    with the path's velocity, heading 0 and no yaw rate; a constraint without a path starts at
    the circle's start. Another system starts as its ``initial_state`` says (its default
    trajectory's start for a trajectory it does not list).
    """
    from . import trajectory as traj  # the registry (imports jax; params itself does not need it)
    con = traj.get(trajectory)
    if system is not None and system != "omni":
        sys_ = S.get(system)
        return dict(sys_.initial_state.get(con.name, sys_.initial_state[sys_.default_trajectory]))
    if traj.BUILTIN.get(con.name) is con and con.name in INITIAL_STATE:
        return dict(INITIAL_STATE[con.name])
    if con.path is None:
        return dict(INITIAL_STATE["circle"])
    x_d, xd_dot, _ = traj.path_and_derivatives(con.path, 0.0)
    return dict(x0=float(x_d[0]), y0=float(x_d[1]), theta0=0.0,
                vx0=float(xd_dot[0]), vy0=float(xd_dot[1]), omega0=0.0)


def default_params(trajectory=None, system=None, **overrides):
    """The project defaults (docs/model.md), with the default start of ``trajectory``.

    Args:
      trajectory: a trajectory name or Constraint (see ``initial_state_defaults``); None: the
        system's default trajectory (the omni robot's: the circle).
      system: a system name or System (None: the omni robot); the result is of its type.
      **overrides: any field of the system's parameter type.
    Raises:
      ValueError: on an unknown name or an invalid value (see ``validate``).
    """
    sys_ = S.get(system or "omni")
    if trajectory is None:
        trajectory = sys_.default_trajectory
    cls = sys_.params
    base = dict(cls()._asdict())
    base.update(initial_state_defaults(trajectory, None if sys_.name == "omni" else sys_))
    names = cls._fields
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r}; known: {', '.join(names)}")
    base.update({k: float(v) for k, v in overrides.items()})
    p = cls(**base)
    validate(p)
    return p


def system_of(p):
    """The registered System whose parameter type p is (p: an instance or the type; ValueError if none)."""
    ptype = p if isinstance(p, type) else type(p)
    for sys_ in S.SYSTEMS.values():
        if issubclass(ptype, sys_.params):
            return sys_
    raise ValueError(f"no registered system has the parameter type {ptype.__name__}")


def validate(p) -> None:
    """Raise ValueError naming the first invalid field of a parameter tuple of Python floats."""
    fields = set(type(p)._fields)
    for name, v in p._asdict().items():
        v = float(v)
        if not (math.isfinite(v) or (name in MAY_BE_INF and v == math.inf)):
            raise ValueError(f"parameter {name} must be finite, got {v}")
    for name in POSITIVE:
        if name in fields and not getattr(p, name) > 0:
            raise ValueError(f"parameter {name} must be > 0, got {getattr(p, name)}")
    for name in NON_NEGATIVE:
        if name in fields and getattr(p, name) < 0:
            raise ValueError(f"parameter {name} must be >= 0, got {getattr(p, name)}")
    if not p.U_max > 0:
        raise ValueError(f"parameter U_max must be > 0 (inf: no limit), got {p.U_max}")
    if float(p.noise_seed) != int(p.noise_seed) or p.noise_seed >= 2 ** 32:
        raise ValueError(f"parameter noise_seed must be an integer in [0, 2^32), got {p.noise_seed}")
    if isinstance(p, Params):
        validate_omni(p)
    else:
        sys_ = system_of(p)
        if sys_.validate is not None:
            sys_.validate(p)


def validate_omni(p) -> None:
    """The omni robot's plant checks (floats)."""
    if not abs(p.dm) < p.m:
        raise ValueError(f"|dm| must be < m so the true mass stays positive, got dm={p.dm}, m={p.m}")
    if not (p.dT1 > -1 and p.dT2 > -1):
        raise ValueError("dT1 and dT2 must be > -1 (true T1, T2 positive)")


def _number(v, what: str) -> float:
    """A JSON/TOML number as a finite float, or ValueError naming ``what``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{what} must be a number, got {type(v).__name__}")
    try:
        x = float(v)
    except OverflowError:
        raise ValueError(f"{what} is too large for a float") from None
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {x}")
    return x


#: the top-level keys of a gains file in its {"params": ...} form (tune's gains.json writes them all)
GAINS_FILE_KEYS = ("controller", "trajectory", "system", "params", "tuned", "T", "dt", "hardware")


def gains_from_mapping(data, source: str = "gains", names=None) -> tuple:
    """Parameter overrides from a parsed gains file.

    Accepts {name: value} or {"controller": ..., "trajectory": ..., "params": {name: value}}.

    Args:
      data: the parsed JSON value.
      source: what to call it in messages (the file name).
      names: the parameter names it may set (default: the omni robot's, PARAM_NAMES).
    Returns:
      (controller or None, {name: float}).
    Raises:
      ValueError naming the source and the offending key.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{source} must hold a JSON object, got {type(data).__name__}")
    CONTROLLERS = control.CONTROLLERS
    names = PARAM_NAMES if names is None else tuple(names)
    controller = data.get("controller")
    if controller is not None and controller not in CONTROLLERS:
        raise ValueError(f"{source}: unknown controller {controller!r}; known: {', '.join(CONTROLLERS)}")
    if "params" in data:
        unknown = sorted(set(data) - set(GAINS_FILE_KEYS))
        if unknown:
            raise ValueError(f"{source}: unknown top-level key {unknown[0]!r}; known: {', '.join(GAINS_FILE_KEYS)}")
        values = data["params"]
        if not isinstance(values, dict):
            raise ValueError(f"{source}: 'params' must be an object of name: value, got {type(values).__name__}")
    else:
        values = {k: v for k, v in data.items() if k not in ("controller", "trajectory", "system", "hardware")}
    out = {}
    for k, v in values.items():
        if k not in names:
            raise ValueError(f"{source}: unknown parameter {k!r}")
        if v is None and k in MAY_BE_INF:  # JSON has no inf: null is "no limit"
            out[k] = math.inf
            continue
        out[k] = _number(v, f"{source}: {k}")
    return controller, out


#: The owners of a parameter type's fields, in order (``by_owner``).
OWNERS = ("plant", "arc", "law", "pid", "hardware", "metrics", "start")


def by_owner(p):
    """p's fields grouped by owner: a dict of NamedTuples {plant, arc, law, pid, hardware,
    metrics, start} (each its own pytree; ``from_owners`` puts them back). The flat type stays
    what the loop vmaps and differentiates; this is the view by owner."""
    from collections import namedtuple
    sys_ = system_of(p)
    qs, vs = sys_.start
    groups = {"arc": ARC_GAINS, "law": LAW_GAINS, "pid": PID_GAINS, "hardware": HARDWARE,
              "metrics": METRIC_PARAMS, "start": tuple(qs) + tuple(vs)}
    taken = {f for g in groups.values() for f in g}
    groups = {"plant": tuple(f for f in p._fields if f not in taken), **groups}
    return {k: namedtuple(k.capitalize(), groups[k])(*(getattr(p, f) for f in groups[k])) for k in OWNERS}


def from_owners(groups: dict, ptype=Params):
    """The flat parameter tuple of type ``ptype`` from ``by_owner``'s groups."""
    flat = {f: v for g in groups.values() for f, v in g._asdict().items()}
    return ptype(**flat)
