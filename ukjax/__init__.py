"""ukjax: a differentiable, batched JAX simulator of Udwadia-Kalaba adaptive robust
constraint-following control of a three-wheeled omnidirectional robot, with a PID baseline."""
from . import xla as _xla

_xla.apply()  # before JAX starts: XLA:CPU compiles each time loop whole (ukjax/xla.py)

from .params import Params, default_params, PARAM_NAMES, ARC_GAINS, PID_GAINS
from .sim import Config, rollout, METRIC_NAMES
from .ukfe import udwadia_kalaba, udwadia_kalaba_full_rank, constraint_force
from .trajectory import Constraint, path_constraint, register as register_trajectory, TRAJECTORIES
from .objective import objective, Weights, needed as objective_needs
from .sim import simulate

from ._version import __version__
