"""The system interface: a mechanical system is data passed to the loop, not a module it imports.

A ``System`` says what the closed loop needs of a plant with n coordinates q and k inputs u:

    true dynamics     M(q, t) q_ddot = Q(q, q_dot, t) + F,   F = force(p, q, u)   (``acceleration``)
    nominal model     M_bar (diagonal), h = C_bar q_dot + G_bar: what the controller knows (``nominal``)
    inputs            u = to_inputs(p, q, tau): the physical actuator values (volts for the
                      robots) that produce the generalised force tau under the nominal model;
                      ``ideal_force`` is the true F for u = to_inputs(tau) without a limit
    input matrix      B_bar(q) (n, k) for an underactuated system (k < n, or structural
                      constraints): the UK law then takes its input-level form (control.py);
                      None for a fully actuated system, where the paper's law is used as it is

plus its parameter type (a flat NamedTuple: its plant and start fields with the shared groups of
params.py), its start, the trajectories it can follow and their default steps. Everything is on
components (tuples of scalars), as in the rest of the loop. The shipped systems live in
ukjax/systems/ (omni: the paper's robot; diffdrive; carts); ``register`` adds a user's.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional


@dataclasses.dataclass(frozen=True, eq=False)
class System:
    """A mechanical system (see the module docstring). Hashable by identity: a static jit argument.

    Attributes:
      name: registry name (``--system NAME``).
      description: one line for ``--help`` and the docs.
      coords: names of the n coordinates q.
      inputs: names of the k inputs; the metrics are U_<name>_rms (omni: A, B, C).
      input_unit: the inputs' physical unit (omni, diffdrive: V).
      errors: names of the tracked output's components; the metrics are e_<name>_rms.
      params: the system's parameter type (params.make_params), its defaults the system's defaults.
      info: {field: (unit, description)} of the system's own fields (plant and start).
      start: ((names of the q0 fields), (names of the q_dot0 fields)) in ``params``.
      trajectories: the trajectory names it follows by default; the first is its default.
      default_dt: {trajectory: RK4 step [s]} (others: params.FALLBACK_DT).
      initial_state: {trajectory: {start field: value}} (others: the first trajectory's).
      nominal: (p, q, q_dot) -> (M_bar diagonal n-tuple, h n-tuple).
      acceleration: (p, t, q, q_dot, force) -> true q_ddot n-tuple (structural constraints included).
      to_inputs: (p, q, tau, aux=None) -> inputs k-tuple (nominal map from generalised force).
      force: (p, q, u, aux=None) -> the true generalised force of inputs u (n-tuple).
      ideal_force: (p, q, tau) -> force(p, q, to_inputs(p, q, tau)) without a limit.
      prepare: q -> aux, what to_inputs and force share at one state (omni: sin and cos of the
        heading, computed once), or None.
      input_matrix: (p, q) -> nominal B (n, k) array, or None (fully actuated: the paper's law).
      sampled: ((field, kind), ...) what tune's robust and held-out plants draw (tune.KINDS:
        'mass' U(0, dm_max), 'rel' +-dT_half, 'pos' +-pos_half, 'vel' +-vel_half around the base).
      mass: the field that bounds the mass variation (the distribution's dm_max < it).
      distribution: PlantDistribution overrides for this system (tune.PlantDistribution).
      validate: (p) -> None, raises ValueError naming a bad plant field (floats).
    """
    name: str
    description: str
    coords: tuple
    inputs: tuple
    input_unit: str
    errors: tuple
    params: type
    info: dict
    start: tuple
    trajectories: tuple
    default_dt: dict
    initial_state: dict
    nominal: Callable
    acceleration: Callable
    to_inputs: Callable
    force: Callable
    ideal_force: Callable
    prepare: Optional[Callable] = None
    input_matrix: Optional[Callable] = None
    sampled: tuple = ()
    mass: str = "m"
    distribution: dict = dataclasses.field(default_factory=dict)
    validate: Optional[Callable] = None

    @property
    def n(self) -> int:
        return len(self.coords)

    @property
    def k(self) -> int:
        return len(self.inputs)

    @property
    def fully_actuated(self) -> bool:
        """The paper's generalised-force law applies (no input matrix given)."""
        return self.input_matrix is None

    @property
    def default_trajectory(self) -> str:
        return self.trajectories[0]

    def start_state(self, p):
        """(q0, q_dot0) as tuples of p's start fields."""
        qs, vs = self.start
        return tuple(getattr(p, f) for f in qs), tuple(getattr(p, f) for f in vs)


#: The registry: name -> System (``import ukjax`` imports ukjax.systems, which registers the
#: shipped ones; this module imports no system).
SYSTEMS: dict = {}


def register(system: System) -> System:
    """Make a system available by name (``Config(system=NAME)``, ``--system NAME``). Returns it."""
    if not isinstance(system, System):
        raise TypeError(f"register takes a System, got {type(system).__name__}")
    SYSTEMS[system.name] = system
    return system


def get(name) -> System:
    """Look up a system by name (a System passes through)."""
    if isinstance(name, System):
        return name
    try:
        return SYSTEMS[name]
    except KeyError:
        raise ValueError(f"unknown system {name!r}; known: {', '.join(SYSTEMS)}") from None


def names() -> tuple:
    """The registered systems' names (the shipped ones first; ``import ukjax`` registers them)."""
    return tuple(SYSTEMS)
