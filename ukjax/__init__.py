"""ukjax: a differentiable, batched JAX simulator of Udwadia-Kalaba adaptive robust
constraint-following control of a three-wheeled omnidirectional robot, with a PID baseline, and of
any mechanical system given as a ``System`` (ukjax.system; shipped: omni, diffdrive, carts)."""
from . import xla as _xla

_xla.apply()  # before JAX starts: XLA:CPU compiles each time loop whole (ukjax/xla.py)

from . import systems as _systems  # noqa: F401  (registers the shipped systems: omni, diffdrive, carts)
from .params import Params, default_params, PARAM_NAMES, ARC_GAINS, PID_GAINS
from .sim import Config, rollout, METRIC_NAMES
from .ukfe import udwadia_kalaba, udwadia_kalaba_full_rank, constraint_force
from .trajectory import Constraint, path_constraint, register as register_trajectory, TRAJECTORIES
from .objective import objective, Weights, needed as objective_needs
from .system import System, register as register_system
from .control import ControllerSpec, register as register_controller, register_law
from .sim import simulate
from ._version import __version__


def load(path):
    """The labelled results of a ukjax output folder as an xarray Dataset (issue 34): a sweep's
    results.nc (dimensions: the grid axes and the sample axis), a simulate folder's time series,
    a tune folder's history. See ukjax.app.dataset.load; the reader lives in the shell (files),
    imported on first use, so that ``import ukjax`` stays free of file I/O and of xarray."""
    import importlib
    return importlib.import_module("ukjax.app.dataset").load(path)
