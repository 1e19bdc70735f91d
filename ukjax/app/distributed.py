"""Several processes, one program (``--distributed``): start-up, agreement, shutdown.

JAX's multi-controller runtime does the work: every process runs the same command, calls
``jax.distributed.initialize`` before any other JAX call (``initialize`` here), and from then on
``jax.devices()`` lists the devices of every process; the batch mesh spans them all, each process
feeds its own shards (``jax.make_array_from_callback``) and process 0 alone writes files.
Collectives run over gloo on CPU (set here, before initialize) and NCCL on GPUs.

What this module adds around the runtime, so that no process ever waits forever:
  * a start-up deadline (``--init-timeout``): a coordinator that cannot be reached, or peers that
    never come, give one line on stderr and exit 2 after that many seconds (a watchdog thread:
    the runtime itself aborts with a C++ stack trace, later);
  * ``settle`` / ``exchange``: every process passes its own outcome (None or an exception) and
    a payload; all of them receive every payload, or all raise the same one-line error (the
    first failing process's, named when it is not process 0). A refusal of process 0 (a lock, a
    folder holding another run, a full disk, a budget) thus stops every process alike;
  * ``preempted(step)``: JAX's preemption service catches SIGTERM (what batch schedulers send
    at the time limit) in any process and makes every process stop at the same step;
  * ``PeerLost`` / ``abandon``: a collective that fails because another process died is
    reported in one line, and the process exits at once (skipping the runtime's shutdown
    barrier, which would wait for the dead process and then abort).
In a single process every function here is a no-op or a plain re-raise.
"""
from __future__ import annotations

import json
import os
import socket
import sys
import threading

from .messages import one_line
from .signals import Terminated  # noqa: F401  (SIGTERM: exit 143; dist.Terminated)

#: default of --init-timeout [s]: how long a process waits for every process to connect
DEFAULT_INIT_TIMEOUT = 120.0
#: the longest --init-timeout accepted [s] (inf or 1e300 would overflow the runtime's deadline)
MAX_INIT_TIMEOUT = 7 * 86400.0
#: the runtime's own deadline is later than ours, so that the watchdog speaks first
_RUNTIME_MARGIN_S = 30
#: exit status of a run abandoned because another process died or became unreachable
LOST_EXIT = 3




class PeerLost(RuntimeError):
    """A collective failed: another process died or cannot be reached."""


def process_index() -> int:
    import jax
    return jax.process_index()


def process_count() -> int:
    import jax
    return jax.process_count()


def is_distributed() -> bool:
    return process_count() > 1


_STATE = {"initialized": None}


def check_flags(distributed: bool, coordinator=None, num_processes=None, process_id=None,
                init_timeout=None) -> None:
    """Refuse (ValueError, one line) launch flags that make no sense, before anything starts."""
    given = [f for f, v in (("--coordinator", coordinator), ("--num-processes", num_processes),
                            ("--process-id", process_id), ("--init-timeout", init_timeout)) if v is not None]
    if given and not distributed:
        raise ValueError(f"{given[0]} needs --distributed")
    if coordinator is not None:
        host, _, port = str(coordinator).rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"--coordinator must be HOST:PORT (a port 1-65535), got {coordinator!r}")
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"--num-processes must be >= 1, got {num_processes}")
    if process_id is not None and (process_id < 0 or (num_processes is not None and process_id >= num_processes)):
        raise ValueError(f"--process-id must be between 0 and --num-processes - 1, got {process_id}")
    if init_timeout is not None and not 0 < init_timeout <= MAX_INIT_TIMEOUT:
        raise ValueError(f"--init-timeout must be a positive number of seconds up to {MAX_INIT_TIMEOUT:g} "
                         f"(a week), got {init_timeout}")


def _check_port_free(coordinator: str) -> None:
    """Process 0 serves the coordinator on the port of --coordinator (all interfaces)."""
    port = int(coordinator.rpartition(":")[2])
    for family, addr in ((socket.AF_INET6, "::"), (socket.AF_INET, "")):
        try:
            s = socket.socket(family, socket.SOCK_STREAM)
        except OSError:
            continue
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((addr, port))
        except OSError as err:
            raise OSError(f"--distributed: process 0 cannot serve the coordinator on port {port}: "
                          f"{err.strerror or err}") from None
        finally:
            s.close()
        return


def initialize(cmd: str, coordinator=None, num_processes=None, process_id=None, devices=None,
               init_timeout=None) -> dict:
    """``jax.distributed.initialize`` with gloo CPU collectives and a start-up deadline.

    Args:
      cmd: the command (for the one-line messages).
      coordinator, num_processes, process_id: the launch flags; any left None is detected by
        JAX from the cluster's environment (SLURM, Open MPI, Cloud TPU, ...).
      devices: devices per process (--devices): on GPUs the first N local GPUs; on CPU the
        host device count was already set by the CLI.
      init_timeout: seconds to wait for every process (DEFAULT_INIT_TIMEOUT).
    Returns:
      {'process_id', 'num_processes', 'coordinator'}. A second call returns the first's result.
    Raises:
      ValueError / OSError (one line) when the launch cannot be worked out; a deadline that
      passes prints one line and exits 2 (the runtime offers no way to cancel its wait).
    """
    if _STATE["initialized"] is not None:
        return _STATE["initialized"]
    import jax
    timeout = DEFAULT_INIT_TIMEOUT if init_timeout is None else float(init_timeout)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if coordinator is not None and process_id == 0:
        _check_port_free(coordinator)
    who = "this process" if process_id is None else f"process {process_id}"
    if num_processes is not None:
        who += f" of {num_processes}"
    where = f"the coordinator {coordinator}" if coordinator else "the coordinator"

    def expired():
        sys.stdout.flush()
        print(f"ukjax {cmd}: error: --distributed: {who} could not connect all processes through {where} "
              f"within {timeout:g} s (--init-timeout); check that every process was started with the same "
              f"--coordinator and --num-processes, and that process 0 is reachable there", file=sys.stderr,
              flush=True)
        os._exit(2)

    watchdog = threading.Timer(timeout, expired)
    watchdog.daemon = True
    watchdog.start()
    kw = {}
    if devices is not None:
        kw["local_device_ids"] = list(range(int(devices)))
    try:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                   process_id=process_id, initialization_timeout=int(timeout) + _RUNTIME_MARGIN_S,
                                   **kw)
    except (ValueError, RuntimeError, TypeError) as err:
        watchdog.cancel()
        msg = (str(err).splitlines() or [type(err).__name__])[0]
        if "should be defined" in msg or "must be defined" in msg:
            raise ValueError("--distributed: no cluster detected (SLURM, Open MPI, ...) to say how the processes "
                             "meet; give --coordinator HOST:PORT --num-processes N --process-id I") from None
        raise ValueError(f"--distributed: {msg}") from None
    try:
        _quiet_first_collective()
    finally:
        watchdog.cancel()
    info = {"process_id": jax.process_index(), "num_processes": jax.process_count(),
            "coordinator": coordinator}
    _STATE["initialized"] = info
    return info


def _quiet_first_collective() -> None:
    """Run a first collective with stdout sent to /dev/null: gloo prints one line on stdout when
    it connects ("[Gloo] Rank 0 is connected to 1 peer ranks..."), and stdout is for data."""
    import numpy as np
    from jax.experimental import multihost_utils
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            try:
                multihost_utils.process_allgather(np.zeros(1, np.int32))
            finally:
                os.dup2(saved, 1)
    finally:
        os.close(saved)


# ---------------------------------------------------------------- agreement

_KINDS = {"ValueError": ValueError, "OSError": OSError, "KeyboardInterrupt": KeyboardInterrupt,
          "Terminated": Terminated, "PeerLost": PeerLost}


def _kind(err: BaseException) -> str:
    for name in ("Terminated", "KeyboardInterrupt", "PeerLost", "ValueError", "OSError"):
        if isinstance(err, _KINDS[name]):
            return name
    return "RuntimeError"


def _allgather_bytes(data: bytes) -> list:
    import numpy as np
    from jax.experimental import multihost_utils
    try:
        sizes = np.asarray(multihost_utils.process_allgather(np.array([len(data)], np.int32))).reshape(-1)
        width = max(1, int(sizes.max()))
        buf = np.zeros(width, np.uint8)
        buf[:len(data)] = np.frombuffer(data, np.uint8)
        rows = np.asarray(multihost_utils.process_allgather(buf)).reshape(len(sizes), width)
    except Exception as err:  # the runtime's error when a peer is gone (gloo: connection reset)
        raise PeerLost(f"lost contact with another process ({one_line(err)})") from None
    return [bytes(rows[i, :int(n)]) for i, n in enumerate(sizes)]


def exchange(err: BaseException | None, payload=None) -> list:
    """Every process's payload (a JSON value), in process order; or the same error everywhere.

    Each process passes its own outcome: None, or the exception it met. When every outcome is
    None, returns [payload of process 0, payload of process 1, ...]. Otherwise every process
    raises: the process that failed re-raises its own exception; the others raise the same
    type with the same one-line message (prefixed with "process I: " unless I is 0). In a single
    process: raises err, or returns [payload]. A collective that fails raises PeerLost.
    """
    if process_count() == 1:
        if err is not None:
            raise err
        return [payload]
    mine = {"kind": _kind(err) if err is not None else None, "msg": one_line(err) if err is not None else None,
            "payload": payload if err is None else None}
    records = [json.loads(b.decode("utf-8")) for b in _allgather_bytes(json.dumps(mine).encode("utf-8"))]
    for i, rec in enumerate(records):
        if rec["kind"] is None:
            continue
        if err is not None and i == process_index():
            raise err
        msg = rec["msg"] if i == 0 else f"process {i}: {rec['msg']}"
        cls = _KINDS.get(rec["kind"], RuntimeError)
        raise cls(msg)
    return [rec["payload"] for rec in records]


def settle(err: BaseException | None) -> None:
    """``exchange`` without payload: go on together, or raise the same error everywhere."""
    exchange(err, None)


def share(payload, err: BaseException | None = None):
    """Process 0's payload on every process (after ``exchange``'s agreement on errors)."""
    return exchange(err, payload if process_index() == 0 else None)[0]


def preempted(step: int) -> bool:
    """True on every process at the same ``step`` once any process got SIGTERM (JAX's preemption
    service catches it once ``initialize`` ran); False without ``initialize`` (a SIGTERM handler
    then raises Terminated directly, see ``on_sigterm``). Call it with 0, 1, 2, ... in every process."""
    if _STATE["initialized"] is None:  # (--distributed with one process: the service owns SIGTERM too)
        return False
    from jax.experimental import multihost_utils
    try:
        return bool(multihost_utils.reached_preemption_sync_point(step))
    except RuntimeError:  # preemption service disabled
        return False


class on_sigterm:
    """Within the block, SIGTERM raises Terminated (as Ctrl-C raises KeyboardInterrupt) in a
    single process; with ``distributed`` JAX's preemption service owns SIGTERM (``preempted``).
    Outside the main thread (a library caller's thread) it changes nothing. Touches no JAX
    backend (it may be entered before ``initialize``)."""

    def __init__(self, distributed: bool = False):
        self.distributed = distributed

    def __enter__(self):
        import signal
        self.old = None
        if self.distributed or threading.current_thread() is not threading.main_thread():
            return self

        def handler(signum, frame):
            raise Terminated()

        try:
            self.old = signal.signal(signal.SIGTERM, handler)
        except (ValueError, OSError):
            self.old = None
        return self

    def __exit__(self, *exc):
        import signal
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)
        return False


def abandon(line: str, code: int = LOST_EXIT) -> None:
    """Print one line on stderr and exit now: the runtime's shutdown barrier would wait for a
    process that is gone, then abort with a stack trace."""
    try:
        sys.stdout.flush()
    except Exception:
        pass
    print(line, file=sys.stderr, flush=True)
    os._exit(code)


def launch_flags(distributed: bool, coordinator=None, num_processes=None, process_id=None,
                 init_timeout=None) -> list:
    """The launch flags of this process, as given (for the resume command)."""
    if not distributed:
        return []
    out = ["--distributed"]
    for flag, v in (("--coordinator", coordinator), ("--num-processes", num_processes),
                    ("--process-id", process_id), ("--init-timeout", init_timeout)):
        if v is not None:
            out += [flag, f"{v:g}" if isinstance(v, float) else str(v)]
    return out
