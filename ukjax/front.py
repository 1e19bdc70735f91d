"""Pareto fronts of two or three metrics over a controller's gains (``ukjax front``, issue 32).

The search: K CMA-ES runs (evosax, as tune's), each minimising its own scalarisation of the
objectives, evaluated together: every generation is ONE jitted program that asks all K runs for
their candidates, runs the K x population (x plants x noise seeds) rollouts in one vmap and tells
every run its fitness. The search space is tune's: z = log(gains) - log(start), within +-log(box)
(candidates outside are evaluated at their clip onto the box and penalised by |z - clip(z)|^2).

Run k minimises an augmented Chebyshev scalarisation of the objectives' logs,
    s_k = max_i w_ki u_i + AUGMENT sum_i u_i,   u_i = (log max(f_i, FLOOR) - lo_i) / span_i,
where lo_i .. lo_i + span_i is objective i's log range over the non-dominated feasible candidates
found so far (updated every generation; a unit or reference value of a metric changes nothing),
and the weights are the simplex lattice, corners included (``scalarisation_weights``). The first
generation (EXPLORE) samples the box uniformly, as NSGA-II starts; each run then starts from the
explored candidate best for its scalarisation. A candidate that chatters, is lost or diverges
(on any of its rollouts) is infeasible: its fitness is INFEASIBLE plus how far it is from
feasible (the log of the chattering or lost ratio, metrics.py's flags read as ratios), so that a
search that starts where every candidate chatters is led out.

Every candidate evaluated is kept (the archive). The front is the non-dominated set of the
feasible candidates (``nondominated``, a NumPy check), thinned to ``points`` by crowding
distance (``thin``) with the extremes kept. Its hypervolume (``hypervolume``, exact for 2 and 3
objectives) is taken against a reference point (``reference_point``), and its knee
(``knee``) is the point closest to the ideal point once each objective's logarithm is scaled to
[0, 1] over the front.

Pure: no files, no printing; ``search`` and ``front_and_evaluate`` are what ``ukjax front`` runs,
ukjax.app.front writes the outputs.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import time
from typing import Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import tune, xla
from .metrics import CHATTER_FLOOR_V, CHATTER_FRACTION, FLAG_METRICS, LOST_FRACTION, LOST_MIN_SIZE, METRIC_NAMES
from .objective import Weights, needed, objective
from .params import PARAM_NAMES, Params
from .sim import Config, check_run, path_size, rollout, simulate, with_hardware

#: what --objectives may name: every float metric of a rollout, and the objective J
OBJECTIVES = tuple(m for m in METRIC_NAMES if m not in FLAG_METRICS) + ("objective",)
MIN_OBJECTIVES, MAX_OBJECTIVES = 2, 3
RUNS = {2: 8, 3: 10}    # CMA-ES runs (scalarisations) by default, per number of objectives
POPULATION = 16         # candidates per run and generation
GENERATIONS = 32        # default: 8 x 16 x 32 = 4096 rollouts for two objectives
POINTS = 12             # front points written by default (at least 8)
MIN_POINTS = 8          # fewer non-dominated feasible candidates than this: the caller warns
EXPLORE = 1             # generations sampling the box uniformly before the runs start from their best
AUGMENT = 0.05          # the augmented Chebyshev scalarisation's sum term
SPAN_MIN = 1e-6         # the least span of an objective's log in the scalarisation
FLOOR = 1e-12           # log(max(f, FLOOR)): a metric that is 0 (sat_frac) stays finite
INFEASIBLE = 1e3        # fitness of an infeasible candidate: INFEASIBLE + its violation
DIVERGED = 100.0        # the violation of a diverged rollout (or one with a non-finite objective)
REF_MARGIN = 1.1        # the reference point: REF_MARGIN x the worst value over the front and the start
#: the metrics the search's rollouts compute besides the objectives: what the flags read
FLAG_INPUTS = ("U_tv", "U_peak_ss", "e_max")


class SettingError(tune.SettingError):
    """A front setting out of range, worded with argument names in braces (see tune.SettingError)."""
    ARGS = tune.SettingError.ARGS + ("objectives", "generations", "runs", "points", "reference")


def parse_objectives(spec) -> tuple:
    """'e_ss_rms,U_rms' (or a sequence of names) -> ('e_ss_rms', 'U_rms'), checked: 2 or 3
    distinct names of OBJECTIVES. Raises SettingError naming ``objectives``."""
    if spec is None:
        raise SettingError("{objectives} is required (two or three metrics, e.g. e_ss_rms,U_rms)")
    names = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else [str(s).strip() for s in spec]
    if any(not n for n in names):
        raise SettingError("{objectives} {v!r} has an empty name", v=spec if isinstance(spec, str) else ",".join(names))
    for n in names:
        if n not in OBJECTIVES:
            why = "a flag, not a number to minimise" if n in FLAG_METRICS else "not a metric"
            raise SettingError("{objectives}: unknown metric {n!r} ({why}); known: {known}", n=n, why=why,
                               known=", ".join(OBJECTIVES))
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SettingError("{objectives}: {n} is given twice", n=dup[0])
    if not MIN_OBJECTIVES <= len(names) <= MAX_OBJECTIVES:
        raise SettingError("{objectives} needs 2 or 3 metrics, got {k} ({v})", k=len(names), v=",".join(names))
    return tuple(names)


def check_settings(generations: int, runs: Optional[int], population: int, box: float, points: int) -> None:
    """Raise SettingError for a search setting out of range."""
    def whole(v, lo):
        return not isinstance(v, bool) and isinstance(v, int) and v >= lo
    if not whole(generations, 1):
        raise SettingError("{generations} must be an integer >= 1, got {v!r}", v=generations)
    if runs is not None and not whole(runs, 2):
        raise SettingError("{runs} must be an integer >= 2 (one scalarisation per run), got {v!r}", v=runs)
    if not whole(population, 2):
        raise SettingError("{population} must be an integer >= 2 (CMA-ES ranks its candidates), got {v!r}",
                           v=population)
    if not (isinstance(box, (int, float)) and not isinstance(box, bool) and math.isfinite(box) and box > 1):
        raise SettingError("{box} must be a factor > 1 (the gains stay within start / F .. start x F), got {v!r}",
                           v=box)
    if not whole(points, 2):
        raise SettingError("{points} must be an integer >= 2, got {v!r}", v=points)


def scalarisation_weights(n_obj: int, runs: Optional[int] = None) -> np.ndarray:
    """(K, n_obj) weights, each row >= 0 and summing to 1: the simplex lattice a / H over the
    compositions a of H into n_obj parts, its corners included (a run of one objective alone:
    the augmentation term keeps its result Pareto-optimal). Two objectives: K = runs (H = runs -
    1; default RUNS[2]); three: the smallest lattice with at least ``runs`` rows (H = 3 gives 10,
    RUNS[3])."""
    runs = RUNS[n_obj] if runs is None else int(runs)
    H = 0
    while math.comb(H + n_obj - 1, n_obj - 1) < runs:
        H += 1
    rows = [a for a in itertools.product(range(H + 1), repeat=n_obj) if sum(a) == H]
    w = np.asarray(rows, float) / max(H, 1)
    return w[np.lexsort(w.T[::-1])]


# --- the rollouts of a generation ---

def _flag_config(cfg: Config, objectives: Sequence[str]) -> Config:
    """cfg computing only what the search reads: the objectives, and the flags' inputs."""
    want = set(FLAG_INPUTS) | {"chattering", "lost"}
    for o in objectives:
        want |= set(needed(Weights(), hardware=cfg.actuated)) if o == "objective" else {o}
    return dataclasses.replace(cfg, metrics=tuple(sorted(want)), record_every=0)


def _row_values(cfg: Config, objectives: Sequence[str]) -> Callable:
    """p -> (objective values (M,), violation): one rollout of the search. violation <= 0 for a
    feasible rollout (neither chattering nor lost nor diverged); else how far from feasible."""
    c = _flag_config(cfg, objectives)
    h_update = cfg.control_period if cfg.sampled else cfg.step
    lost_at = LOST_FRACTION * max(path_size(cfg.constraint, cfg.n_steps * cfg.step), LOST_MIN_SIZE)

    def one(p):
        m, _ = rollout(c, p)
        vals = jnp.stack([objective(m) if o == "objective" else m[o] for o in objectives])
        chat = m["U_tv"] * h_update / (CHATTER_FRACTION * jnp.maximum(m["U_peak_ss"], CHATTER_FLOOR_V))
        lost = m["e_max"] / lost_at
        with_margin = jnp.log(jnp.maximum(jnp.maximum(chat, lost), 1e-300))
        bad = m["diverged"] | ~jnp.all(jnp.isfinite(vals))
        # the flags themselves decide (the ratios are what they compare): infeasible means flagged
        flagged = m["chattering"] | m["lost"] | bad
        violation = jnp.where(bad, DIVERGED, jnp.where(flagged, jnp.maximum(with_margin, 0.0) + 1e-3, -1.0))
        return vals, violation

    return one


def candidate_values(cfg: Config, names: Sequence[str], objectives: Sequence[str], batched: bool) -> Callable:
    """(thetas (N, P) natural units, data) -> (values (N, M), violation (N,)): every candidate's
    objectives (the mean over its rollouts: the nominal plant, or the rows of a plant x seed batch)
    and its worst violation (> 0: infeasible). ONE vmap of N x B rollouts, spread over the devices
    when they divide evenly."""
    names = tuple(names)
    one = _row_values(cfg, objectives)

    def f(thetas, plants):
        N = thetas.shape[0]
        B = int(plants.dm.shape[0]) if batched else 1
        tb = jnp.repeat(thetas, B, axis=0) if B > 1 else thetas
        mesh = tune._batch_mesh(N * B)
        if mesh is not None:
            from jax.sharding import NamedSharding, PartitionSpec
            tb = jax.lax.with_sharding_constraint(tb, NamedSharding(mesh, PartitionSpec("batch", None)))
        if batched:
            pb = Params(*(jnp.tile(v, N) if fld in tune.SAMPLED else v for fld, v in zip(PARAM_NAMES, plants)))
            vals, viol = jax.vmap(lambda th, p: one(tune.with_gains(p, names, th)),
                                  in_axes=(0, tune.plant_axes()))(tb, pb)
        else:
            vals, viol = jax.vmap(lambda th: one(tune.with_gains(plants, names, th)))(tb)
        vals = vals.reshape(N, B, -1)
        viol = viol.reshape(N, B)
        return jnp.mean(vals, axis=1), jnp.max(viol, axis=1)

    return f


@functools.lru_cache(maxsize=8)
def _search_program(cfg: Config, names: tuple, objectives: tuple, batched: bool, weights: tuple,
                    population: int, half: float):
    """(init(key), generation(states, key, u0, data)) of K CMA-ES runs at once (K = len(weights)):
    one generation (K asks, the K x population candidates' rollouts, K tells) is one program."""
    W = jnp.asarray(weights, jnp.result_type(float))
    K, n = W.shape[0], len(names)
    es, params = tune._cma_es(population, n, tune.CMA_SIGMA * half)
    values = candidate_values(cfg, names, objectives, batched)

    def init(key, means, std):
        keys = jax.random.split(key, K)
        p0 = params.replace(std_init=jnp.asarray(std, jnp.result_type(float)))
        states = jax.vmap(lambda k, m: es.init(k, m, p0))(keys, means)
        return jax.tree.map(lambda x: jnp.asarray(x).astype(jnp.asarray(x).dtype), states)

    def generation(states, key, u0, data, lo, span, explore):
        k_ask, k_tell = jax.random.split(key)
        # the runs' states stay whole on every device (replicated, as tune's CMA-ES): only the
        # rollouts are spread over the devices; the states come back as they went in, so every
        # generation runs the one compiled program
        mesh = tune._batch_mesh(K * population * (int(data.dm.shape[0]) if batched else 1))
        whole = lambda x: x  # noqa: E731
        if mesh is not None:
            from jax.sharding import NamedSharding, PartitionSpec
            rep = NamedSharding(mesh, PartitionSpec())
            whole = lambda x: jax.tree.map(lambda v: jax.lax.with_sharding_constraint(v, rep), x)  # noqa: E731
        z, asked = whole(jax.vmap(lambda k, s: es.ask(k, s, params))(jax.random.split(k_ask, K), states))
        # an exploring generation samples the whole box uniformly (as NSGA-II starts) and tells
        # no run: the runs then start afresh from its best candidates (search)
        z = jnp.where(explore, jax.random.uniform(k_ask, z.shape, z.dtype, -half, half), z)
        zc = jnp.clip(z, -half, half)
        vals, viol = whole(values(jnp.exp(u0 + zc).reshape(K * population, n), data))
        vals, viol = vals.reshape(K, population, -1), viol.reshape(K, population)
        # augmented Chebyshev on the objectives' logs scaled by the archive's front so far
        u = (jnp.log(jnp.maximum(vals, FLOOR)) - lo) / span            # (K, P, M)
        s = jnp.max(W[:, None, :] * u, axis=2) + AUGMENT * jnp.sum(u, axis=2)
        fit = jnp.where(viol > 0, INFEASIBLE + viol, s) + jnp.sum((z - zc) ** 2, axis=2)
        fit = jnp.where(jnp.isfinite(fit), fit, INFEASIBLE + DIVERGED)
        told, _ = jax.vmap(lambda k, zz, f, st: es.tell(k, zz, f, st, params))(
            jax.random.split(k_tell, K), z, fit, asked)
        states = jax.tree.map(lambda a, b: jnp.where(explore, a, b), states, told)
        return whole((states, zc, vals, viol))

    return xla.jit(init), xla.jit(generation)


def _best_for_runs(w, vals, viol, z, lo, span) -> np.ndarray:
    """(K, P) the log-gain offsets z of the candidates best for each run's scalarisation (the
    generation's, in NumPy), among the feasible ones; the start (0) for every run when none is."""
    ok = (viol <= 0) & np.all(np.isfinite(vals), axis=1)
    if not ok.any():
        return np.zeros((w.shape[0], z.shape[1]))
    u = (np.log(np.maximum(vals[ok], FLOOR)) - lo) / span
    s = (w[:, None, :] * u[None]).max(axis=2) + AUGMENT * u.sum(axis=1)[None]
    return z[ok][np.argmin(s, axis=1)]


def _update_front(front_lv: Optional[np.ndarray], vals: np.ndarray, viol: np.ndarray) -> Optional[np.ndarray]:
    """The non-dominated logs of the feasible candidates so far, given those of the generations
    before (front_lv, None: none yet) and a generation's values and violations."""
    v = vals[(viol <= 0) & np.all(np.isfinite(vals), axis=1)]
    if not len(v):
        return front_lv
    lv = np.log(np.maximum(v, FLOOR))
    lv = lv if front_lv is None else np.concatenate([front_lv, lv])
    return lv[nondominated(lv)]


def _scaling(front_lv: Optional[np.ndarray], M: int) -> tuple:
    """(lo, span) of the scalarisations for the next generation: each objective's log from its
    least value over the feasible candidates so far (lo: the front's least) to its largest over
    their non-dominated set (lo + span), span at least SPAN_MIN; (0, 1) before any is feasible
    (the ranking is then the violations' alone)."""
    if front_lv is None:
        return np.zeros(M), np.ones(M)
    lo = front_lv.min(axis=0)
    return lo, np.maximum(front_lv.max(axis=0) - lo, SPAN_MIN)


class Archive(NamedTuple):
    """Every candidate the search evaluated (row order: generation, run, candidate)."""
    theta: np.ndarray       # (N, P) gains, natural units
    values: np.ndarray      # (N, M) objectives (means over the batch when there is one)
    violation: np.ndarray   # (N,) > 0: infeasible (chattering, lost or diverged somewhere)
    generation: np.ndarray  # (N,) int, 1..G
    run: np.ndarray         # (N,) int, the scalarisation 0..K-1
    seconds: float          # wall time of the generations


def search(cfg: Config, base: Params, names: Sequence[str], objectives: Sequence[str],
           generations: int = GENERATIONS, runs: Optional[int] = None, population: int = POPULATION,
           box: float = tune.BOX, plants: Optional[Params] = None, seed: int = 0,
           progress: Optional[Callable[[int, int], None]] = None, explore: int = EXPLORE) -> Archive:
    """Run the K CMA-ES runs for ``generations`` and return every candidate (Archive).

    The first ``explore`` generations (when generations > explore) sample the box uniformly and
    tell no run; every run then starts from the candidate best for its scalarisation (without
    exploration, or with no feasible candidate, from base's gains, z = 0), with step size
    CMA_SIGMA log(box) as tune's CMA-ES. PRNGKey(seed) folded with 5 drives them. plants: None (the nominal plant) or a batch (tune's
    sample_plants / with_noise_seeds), whose mean objectives the runs minimise. progress:
    callback(generation, feasible candidates so far).
    """
    names, objectives = tuple(names), tuple(objectives)
    tune.check_start(base, names)
    check_run(cfg, base)
    cfg = with_hardware(cfg, base)
    batched = plants is not None
    data = tune._shard_batch(tune._as_arrays(plants)) if batched else tune._as_arrays(base)
    w = scalarisation_weights(len(objectives), runs)
    half = math.log(box)
    init, generation = _search_program(cfg, names, objectives, batched, tuple(map(tuple, w.tolist())),
                                       int(population), half)
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 5)
    mesh = tune._batch_mesh(w.shape[0] * population * (int(plants.dm.shape[0]) if batched else 1))
    dtype = jnp.result_type(float)

    def start(means, k, std):
        st = init(jax.random.fold_in(key, k), jnp.asarray(means, dtype), jnp.asarray(std, dtype))
        if mesh is not None:  # as the generations return it: one compiled program for them all
            from jax.sharding import NamedSharding, PartitionSpec
            st = jax.device_put(st, NamedSharding(mesh, PartitionSpec()))
        return st

    n_explore = explore if generations > explore else 0
    sigma = tune.CMA_SIGMA * half
    states = start(np.zeros((w.shape[0], len(names))), 0, sigma)
    u0 = jnp.log(jnp.asarray([float(getattr(base, n)) for n in names], jnp.result_type(float)))
    u0_np = np.asarray(u0)
    th, va, vi, gen, run = [], [], [], [], []
    M = len(objectives)
    front_lv = None
    n_ok = 0
    t0 = time.perf_counter()
    for g in range(1, generations + 1):
        lo, span = _scaling(front_lv, M)
        if g == n_explore + 1 and n_explore:  # each run from the explored candidate best for it
            states = start(_best_for_runs(w, np.concatenate(va), np.concatenate(vi),
                                          np.log(np.concatenate(th)) - u0_np, lo, span), g, sigma)
        states, zc, vals, viol = generation(states, jax.random.fold_in(key, g), u0, data,
                                            jnp.asarray(lo, dtype), jnp.asarray(span, dtype),
                                            jnp.asarray(g <= n_explore))
        zc, vals, viol = (np.asarray(tune._gather(x), float) for x in (zc, vals, viol))
        K, P = viol.shape
        th.append(np.exp(u0_np + zc.reshape(K * P, -1)))
        va.append(vals.reshape(K * P, -1))
        vi.append(viol.reshape(-1))
        front_lv = _update_front(front_lv, va[-1], vi[-1])
        gen.append(np.full(K * P, g))
        run.append(np.repeat(np.arange(K), P))
        n_ok += int(np.sum(viol <= 0))
        if progress:
            progress(g, n_ok)
    secs = time.perf_counter() - t0
    return Archive(np.concatenate(th), np.concatenate(va), np.concatenate(vi), np.concatenate(gen),
                   np.concatenate(run), secs)


# --- the front: non-domination, thinning, hypervolume, knee (NumPy) ---

def dominates(a, b) -> bool:
    """a dominates b (minimisation): no worse in every objective and better in one."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return bool(np.all(a <= b) and np.any(a < b))


def nondominated(values, chunk: int = 512) -> np.ndarray:
    """(N,) bool: the rows of values (N, M) that no other row dominates (minimisation; equal rows
    do not dominate each other). Rows with a non-finite value are never non-dominated."""
    v = np.asarray(values, float)
    ok = np.all(np.isfinite(v), axis=1)
    out = ok.copy()
    idx = np.flatnonzero(ok)
    vv = v[idx]
    for s in range(0, len(idx), chunk):
        a = vv[s:s + chunk]                                   # (c, M): is each of these dominated?
        le = np.all(vv[None, :, :] <= a[:, None, :], axis=2)  # (c, N): row j no worse than a_i
        lt = np.any(vv[None, :, :] < a[:, None, :], axis=2)
        out[idx[s:s + chunk]] = ~np.any(le & lt, axis=1)
    return out


def pareto_ranks(values) -> np.ndarray:
    """(N,) int: non-dominated sorting, 1 for the non-dominated rows, 2 for those of the rest, ..."""
    v = np.asarray(values, float)
    rank = np.zeros(len(v), int)
    left = np.arange(len(v))
    r = 1
    while left.size:
        nd = nondominated(v[left])
        if not nd.any():  # non-finite rows
            rank[left] = r
            break
        rank[left[nd]] = r
        left = left[~nd]
        r += 1
    return rank


def _log_unit(values) -> np.ndarray:
    """log(max(values, FLOOR)) scaled to [0, 1] per objective over the rows (a constant column: 0)."""
    lv = np.log(np.maximum(np.asarray(values, float), FLOOR))
    lo, hi = lv.min(axis=0), lv.max(axis=0)
    return (lv - lo) / np.where(hi > lo, hi - lo, 1.0)


def thin(values, n: int) -> np.ndarray:
    """Indices of at most n rows of a front, spread along it: while more are left, drop the row of
    smallest crowding distance (NSGA-II's, on _log_unit values; each objective's extremes have
    infinite distance and stay). Sorted by the first objective."""
    v = np.asarray(values, float)
    keep = list(range(len(v)))
    while len(keep) > n:
        u = _log_unit(v[keep])
        d = np.zeros(len(keep))
        for m in range(u.shape[1]):
            o = np.argsort(u[:, m], kind="stable")
            d[o[0]] = d[o[-1]] = np.inf
            d[o[1:-1]] += u[o[2:], m] - u[o[:-2], m]
        keep.pop(int(np.argmin(d)))
    keep = np.asarray(keep, int)
    return keep[np.lexsort(v[keep].T[::-1])]


def hypervolume(values, ref) -> float:
    """The volume dominated by the rows of values (N, M), M = 2 or 3, and bounded by ``ref``
    (minimisation: the union of the boxes [f, ref]); rows not strictly below ref in every
    objective add nothing. Exact: a sweep for M = 2, slices along the third objective for M = 3."""
    v = np.asarray(values, float)
    ref = np.asarray(ref, float)
    if v.size == 0:
        return 0.0
    v = v[np.all(v < ref, axis=1)]
    if len(v) == 0:
        return 0.0
    if v.shape[1] == 2:
        return _hv2(v, ref)
    if v.shape[1] != 3:
        raise ValueError(f"hypervolume takes 2 or 3 objectives, got {v.shape[1]}")
    v = v[np.argsort(v[:, 2], kind="stable")]
    total = 0.0
    for i in range(len(v)):
        z_hi = v[i + 1, 2] if i + 1 < len(v) else ref[2]
        if z_hi > v[i, 2]:
            total += _hv2(v[:i + 1, :2], ref[:2]) * (z_hi - v[i, 2])
    return float(total)


def _hv2(v, ref) -> float:
    v = v[np.lexsort((v[:, 1], v[:, 0]))]
    total, y = 0.0, ref[1]
    for x, yy in v:
        if yy < y:
            total += (ref[0] - x) * (y - yy)
            y = yy
    return float(total)


def reference_point(front_values, start_values=None) -> np.ndarray:
    """The hypervolume's reference: REF_MARGIN x the largest value of each objective over the
    front's points and (when given and finite) the start's."""
    v = np.asarray(front_values, float)
    worst = v.max(axis=0)
    if start_values is not None:
        s = np.asarray(start_values, float)
        worst = np.where(np.isfinite(s), np.maximum(worst, s), worst)
    return REF_MARGIN * worst


def knee(values) -> int:
    """Index of the front's knee: the row closest (Euclidean) to the ideal point (0, ..., 0) of
    the _log_unit values (each objective's log scaled to [0, 1] over the front)."""
    u = _log_unit(values)
    return int(np.argmin(np.sqrt(np.sum(u ** 2, axis=1))))


# --- the whole job ---

class FrontReport(NamedTuple):
    names: tuple            # the gains searched
    objectives: tuple
    base: Params            # the start (default or given gains, nominal plant)
    archive: Archive
    points: list            # front points: Params (base with the point's gains), by the first objective
    nominal: list           # their nominal metrics (as `ukjax simulate` reports them), incl. objective
    mean: Optional[np.ndarray]  # (n, M) mean objectives over the training batch (None: nominal only)
    mean_flags: Optional[np.ndarray]  # (n, 2) fraction of the batch chattering, lost (None: nominal)
    ranks: np.ndarray       # Pareto rank of each point in the nominal objectives, among the points
    values: np.ndarray      # (n, M) the points' nominal objectives
    hypervolume: float
    reference: np.ndarray   # (M,) the hypervolume's reference point
    knee: int               # index into points
    start: dict             # the start's nominal metrics
    archive_front: int      # non-dominated feasible candidates in the archive (before thinning)
    n_feasible: int         # feasible candidates in the archive
    weights: np.ndarray     # (K, M) the scalarisations
    dropped: int            # candidates dropped because their nominal re-run was flagged
    rollouts: int           # the search's rollouts (candidates x batch rows)
    n_rows: int             # rollouts per candidate (plants x noise seeds; 1: the nominal plant)


def nominal_metrics(cfg: Config, p: Params) -> dict:
    """p's metrics on the nominal plant exactly as `ukjax simulate` with its defaults runs them
    (a record every held sample under sampled control, else every 10 steps; recording does not
    change the metrics), the objective included."""
    n, sub = cfg.n_steps, cfg.steps_per_sample if cfg.sampled else 0
    rec = sub if sub and sub < n else max(1, min(10, n // 2))
    return simulate(dataclasses.replace(cfg, record_every=rec, metrics=None), p).metrics


def _values_of(m: dict, objectives) -> np.ndarray:
    return np.asarray([float(m[o]) for o in objectives], float)


def _feasible(m: dict) -> bool:
    return not (m["chattering"] or m["lost"] or m["diverged"])


def front_and_evaluate(cfg: Config, base: Params, names: Optional[Sequence[str]], objectives: Sequence[str],
                       generations: int = GENERATIONS, runs: Optional[int] = None,
                       population: int = POPULATION, box: float = tune.BOX, points: int = POINTS,
                       n_plants: Optional[int] = None, noise_seeds: Optional[int] = None, seed: int = 0,
                       dist: tune.PlantDistribution = tune.PlantDistribution(), progress=None) -> FrontReport:
    """The whole job of ``ukjax front``: search, select the front, re-run its points nominally.

    The training batch, when --robust or --noise-seeds asks for one, is tune's (plants from
    PRNGKey(seed) folded with 0, noise seeds folded with 4). The front is chosen among the
    archive's feasible, non-dominated candidates (by the values the search minimised) and thinned
    to ``points``; each is re-run alone on the nominal plant (nominal_metrics), and a point whose
    nominal run chatters or is lost is replaced by the next candidate of the archive's front.
    Without a batch the nominal values are those the search saw (to rounding): the points are
    non-dominated in them, and any that is not is dropped.
    """
    objectives = parse_objectives(objectives)
    check_settings(generations, runs, population, box, points)
    names = tune.tuned_names(names, cfg.controller)
    check_run(cfg, base)
    cfg = with_hardware(cfg, base)
    tune.check_start(base, names)
    tune.check_distribution(base, dist)
    tune.check_noise_seeds(noise_seeds, base)
    if n_plants is not None and (isinstance(n_plants, bool) or not isinstance(n_plants, int) or n_plants < 1):
        raise SettingError("{n_plants} must be >= 1, got {v}", v=n_plants)
    key = jax.random.PRNGKey(seed)
    plants = None if n_plants is None else tune.sample_plants(key, base, n_plants, dist, fold=0)
    if noise_seeds is not None:
        plants = tune.with_noise_seeds(jax.random.fold_in(key, 4), base, noise_seeds, plants)
    n_rows = 1 if plants is None else int(plants.dm.shape[0])
    arch = search(cfg, base, names, objectives, generations, runs, population, box, plants, seed, progress)
    w = scalarisation_weights(len(objectives), runs)
    ok = arch.violation <= 0
    cand = np.flatnonzero(ok)
    # identical gains (CMA-ES may clip several candidates onto one box corner) count once
    _, first = np.unique(arch.theta[cand], axis=0, return_index=True)
    cand = cand[np.sort(first)]
    nd = cand[nondominated(arch.values[cand])]
    start = nominal_metrics(cfg, base)
    pool = list(nd[np.lexsort(arch.values[nd].T[::-1])])  # by the first objective
    chosen_idx = [pool[i] for i in thin(arch.values[pool], points)] if pool else []
    params, nominal, taken, dropped = [], [], [], 0
    tried = set()
    while chosen_idx:
        i = chosen_idx.pop(0)
        tried.add(i)
        p = tune.with_gains(base, names, [float(v) for v in arch.theta[i]])
        m = nominal_metrics(cfg, p)
        if _feasible(m):
            params.append(p)
            nominal.append(m)
            taken.append(i)
        else:
            dropped += 1
            rest = [j for j in pool if j not in tried and j not in taken]
            if rest:  # the candidate of the archive's front farthest (log-unit) from those taken
                u = _log_unit(arch.values[pool])
                pos = {j: k for k, j in enumerate(pool)}
                have = [pos[j] for j in taken + chosen_idx] or [pos[rest[0]]]
                d = [min(np.sum((u[pos[j]] - u[h]) ** 2) for h in have) for j in rest]
                chosen_idx.append(rest[int(np.argmax(d))])
    vals = np.asarray([_values_of(m, objectives) for m in nominal], float).reshape(-1, len(objectives))
    if plants is None and len(vals):
        keep = nondominated(vals)
        dropped += int(np.sum(~keep))
        params = [p for p, k in zip(params, keep) if k]
        nominal = [m for m, k in zip(nominal, keep) if k]
        taken = [i for i, k in zip(taken, keep) if k]
        vals = vals[keep]
    order = np.lexsort(vals.T[::-1]) if len(vals) else np.zeros(0, int)
    params, nominal, taken, vals = [params[i] for i in order], [nominal[i] for i in order], \
        [taken[i] for i in order], vals[order]
    mean = mean_flags = None
    if plants is not None and taken:
        mean, mean_flags = batch_means(cfg, names, objectives, arch.theta[taken], plants)
    if len(vals):
        ref = reference_point(vals, _values_of(start, objectives))
        hv = hypervolume(vals, ref)
        kn = knee(vals)
    else:
        ref, hv, kn = np.full(len(objectives), np.nan), 0.0, -1
    return FrontReport(names, objectives, base, arch, params, nominal, mean, mean_flags,
                       pareto_ranks(vals) if len(vals) else np.zeros(0, int), vals, hv, ref, kn, start,
                       int(len(nd)), int(np.sum(ok)), w, dropped, int(len(arch.violation)) * n_rows, n_rows)


def batch_means(cfg: Config, names, objectives, thetas, plants: Params):
    """(mean objectives (n, M), fraction of rows chattering and lost (n, 2)) of each gain set of
    thetas over the batch ``plants`` (one vmap of n x B full rollouts)."""
    cfg0 = dataclasses.replace(with_hardware(cfg, plants), record_every=0, metrics=None)
    B = int(plants.dm.shape[0])
    names = tuple(names)

    def one(th, p):
        m, _ = rollout(cfg0, tune.with_gains(p, names, th))
        vals = jnp.stack([objective(m) if o == "objective" else m[o] for o in objectives])
        return vals, jnp.stack([m["chattering"], m["lost"]]).astype(vals.dtype)

    th = np.repeat(np.asarray(thetas, float), B, axis=0)
    pb = Params(*(jnp.tile(jnp.asarray(v), len(thetas)) if f in tune.SAMPLED else v
                  for f, v in zip(PARAM_NAMES, tune._as_arrays(plants))))
    vals, flags = xla.jit(jax.vmap(one, in_axes=(0, tune.plant_axes())))(jnp.asarray(th), pb)
    n = len(thetas)
    return (np.asarray(vals, float).reshape(n, B, -1).mean(axis=1),
            np.asarray(flags, float).reshape(n, B, 2).mean(axis=1))


def position(values, front, feasible: bool = True) -> str:
    """Where a point of objective values sits against a front's values: 'excluded' (it chatters or
    is lost: not feasible), 'dominated' (a front point dominates it), or 'non-dominated' (on or
    beyond the front: no front point dominates it)."""
    if not feasible:
        return "excluded"
    v = np.asarray(values, float)
    return "dominated" if any(dominates(f, v) for f in np.asarray(front, float)) else "non-dominated"
