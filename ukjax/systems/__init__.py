"""The shipped systems, registered on import: the paper's omnidirectional robot (``omni``), a
differential-drive robot (``diffdrive``) and an underactuated pair of carts (``carts``)."""
from . import omni, diffdrive, carts  # noqa: F401  (each registers itself)
