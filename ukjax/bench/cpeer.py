"""The C roofline peer (issue 12): the benchmark's closed loop hand-written in C.

Circle, ARC (eq. 51), RK4 at a fixed step, float64, the same Table-2 accumulators as the numba
kernel (peers.py), structure of arrays with the lanes innermost (blocks of LANES rollouts, every
state and parameter one array of LANES doubles), OpenMP over the blocks (all cores), built with
``gcc -O3 -march=native -ffast-math -fopenmp`` (-ffast-math lets gcc call glibc's vector sin/cos,
libmvec). It is what the machine can do with this loop when written by hand: the ceiling ukjax
is measured against, not something a user would maintain.

Built on first use into a cache folder (``UKJAX_CPEER_DIR`` or the system temp folder), keyed by
a hash of the source and the flags; ``available()`` says whether a C compiler was found. The
kernel itself is written from the model description, like peers.py (whose parameter layout and
metric finish it shares).

The divergence check does not rely on isfinite (-ffast-math assumes finite values): a rollout is
flagged when the exponent bits of any new state value are all ones, or when its magnitude
exceeds MAX_STATE, and then it is frozen, as in ukjax and the other peers.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile

import numpy as np

from . import peers

#: rollouts per block (the SIMD lanes of the inner loops)
LANES = 8
FLAGS = ("-O3", "-march=native", "-ffast-math", "-fopenmp", "-fPIC", "-shared")

SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>

#define W LANES
#define NP 25
#define CPHI 0.5
#define SPHI 0.8660254037844386
#define MAX_STATE 1e6

typedef struct {
    double m[W], dm[W], I[W], L[W], T1[W], T2[W], dT1[W], dT2[W], fx[W], fy[W], ft[W];
    double Om[W], kc[W], eps[W], ka[W], kb[W], lam[W];
} Par;

/* one evaluation of the closed loop for W lanes at time t (st = sin t, ct = cos t) */
static inline void rhs(const Par *restrict p, double st, double ct,
                       const double *restrict x, const double *restrict y, const double *restrict th,
                       const double *restrict vx, const double *restrict vy, const double *restrict w,
                       const double *restrict al, double d[7][W], double U[3][W], double e[2][W])
{
    const double xd = 0.5 * st + 1.0, yd = 0.5 * ct + 0.5;
    const double xdd = 0.5 * ct, ydd = -0.5 * st;
    const double xddd = -0.5 * st, yddd = -0.5 * ct;
    /* sin and cos in loops of their own: in one loop gcc merges them into sincos, which it
       does not vectorise; alone each becomes a libmvec call (-ffast-math) */
    double sn[W], cs[W];
#pragma omp simd
    for (int l = 0; l < W; l++) sn[l] = sin(th[l]);
#pragma omp simd
    for (int l = 0; l < W; l++) cs[l] = cos(th[l]);
#pragma omp simd
    for (int l = 0; l < W; l++) {
        double ups_x = vx[l] - (xdd - p->lam[l] * (x[l] - xd));
        double ups_y = vy[l] - (ydd - p->lam[l] * (y[l] - yd));
        double bx = xddd - p->lam[l] * (vx[l] - xdd);
        double by = yddd - p->lam[l] * (vy[l] - ydd);
        double c15 = 1.5 * p->T2[l];
        double t1x = p->m[l] * bx + c15 * vx[l];
        double t1y = p->m[l] * by + c15 * vy[l];
        double nq = sqrt(vx[l] * vx[l] + vy[l] * vy[l] + w[l] * w[l]);
        double gt = (nq + 1.0) * (nq + 1.0);
        double Gam = al[l] * gt;
        double sx = ups_x * Gam, sy = ups_y * Gam;
        double ns = sqrt(sx * sx + sy * sy);
        ns = ns > p->eps[l] ? ns : p->eps[l];
        double kk = p->m[l] / p->Om[l];
        double taux = t1x - kk * (p->kc[l] * ups_x + sx / ns * Gam);
        double tauy = t1y - kk * (p->kc[l] * ups_y + sy / ns * Gam);
        double al_dot = p->ka[l] * gt * sqrt(ups_x * ups_x + ups_y * ups_y) - p->kb[l] * al[l];
        double s = sn[l], c = cs[l];
        double sm = s * CPHI - c * SPHI, cm = c * CPHI + s * SPHI;
        double sp = s * CPHI + c * SPHI, cp = c * CPHI - s * SPHI;
        double gx = taux / 1.5, gy = tauy / 1.5;
        double T1 = p->T1[l];
        double UA = (-s * gx + c * gy) / T1;
        double UB = (sm * gx - cm * gy) / T1;
        double UC = (sp * gx - cp * gy) / T1;
        double T1t = (1.0 + p->dT1[l]) * T1, c15t = 1.5 * (1.0 + p->dT2[l]) * p->T2[l];
        double L = p->L[l];
        double Fx = T1t * (-s * UA + sm * UB + sp * UC) - c15t * vx[l] + p->fx[l];
        double Fy = T1t * (c * UA - cm * UB - cp * UC) - c15t * vy[l] + p->fy[l];
        double Ft = T1t * L * (UA + UB + UC) - c15t * 2.0 * L * L * w[l] + p->ft[l];
        double mt = p->m[l] + p->dm[l] * st;
        d[0][l] = vx[l]; d[1][l] = vy[l]; d[2][l] = w[l];
        d[3][l] = Fx / mt; d[4][l] = Fy / mt; d[5][l] = Ft / p->I[l]; d[6][l] = al_dot;
        U[0][l] = UA; U[1][l] = UB; U[2][l] = UC;
        e[0][l] = x[l] - xd; e[1][l] = y[l] - yd;
    }
}

static inline int nonfinite_or_big(double v)
{
    uint64_t b; memcpy(&b, &v, 8);
    return ((b >> 52) & 0x7ff) == 0x7ff || fabs(v) > MAX_STATE;
}

/* P: (B, NP) row-major in peers.COLUMNS order; out: (B, 10) as the numba kernel */
void rollouts(const double *P, long B, long N, double h, double *out)
{
    long nblk = (B + W - 1) / W;
#pragma omp parallel for schedule(dynamic, 1)
    for (long ib = 0; ib < nblk; ib++) {
        Par p;
        double s0[7][W], ts[W], ks[W];
        for (int l = 0; l < W; l++) {
            long i = ib * W + l; if (i >= B) i = B - 1;  /* padding lanes repeat the last row */
            const double *r = P + i * NP;
            p.m[l] = r[0]; p.dm[l] = r[1]; p.I[l] = r[2]; p.L[l] = r[3]; p.T1[l] = r[4]; p.T2[l] = r[5];
            p.dT1[l] = r[6]; p.dT2[l] = r[7]; p.fx[l] = r[8]; p.fy[l] = r[9]; p.ft[l] = r[10];
            p.Om[l] = r[11]; p.kc[l] = r[12]; p.eps[l] = r[13]; p.ka[l] = r[14]; p.kb[l] = r[15];
            p.lam[l] = r[16]; s0[6][l] = r[17]; ts[l] = r[18];
            for (int j = 0; j < 6; j++) s0[j][l] = r[19 + j];
            ks[l] = ceil(ts[l] / h - 1e-6);
        }
        double ex2[W], ey2[W], u2[3][W], ess2[W], emax[W], amax[W], dv[W];
        for (int l = 0; l < W; l++) {
            ex2[l] = ey2[l] = ess2[l] = emax[l] = dv[l] = 0.0;
            u2[0][l] = u2[1][l] = u2[2][l] = 0.0; amax[l] = s0[6][l];
        }
        double d1[7][W], d2[7][W], d3[7][W], d4[7][W], U[3][W], e[2][W], st_[7][W];
        for (long k = 0; k <= N; k++) {
            double t = k * h;
            rhs(&p, sin(t), cos(t), s0[0], s0[1], s0[2], s0[3], s0[4], s0[5], s0[6], d1, U, e);
            int last = k == N;
            double wt = (k == 0 || last) ? 0.5 * h : h;
#pragma omp simd
            for (int l = 0; l < W; l++) {
                double e2 = e[0][l] * e[0][l] + e[1][l] * e[1][l];
                ex2[l] += wt * e[0][l] * e[0][l];
                ey2[l] += wt * e[1][l] * e[1][l];
                u2[0][l] += wt * U[0][l] * U[0][l];
                u2[1][l] += wt * U[1][l] * U[1][l];
                u2[2][l] += wt * U[2][l] * U[2][l];
                double kf = (double)k;
                double wss = kf >= ks[l] ? ((kf == ks[l] || last) ? 0.5 * h : h) : 0.0;
                ess2[l] += wss * e2;
                double en = sqrt(e2);
                emax[l] = (kf >= ks[l] && en > emax[l]) ? en : emax[l];
                amax[l] = s0[6][l] > amax[l] ? s0[6][l] : amax[l];
            }
            if (last) break;
            double hh = 0.5 * h, sh = sin(t + hh), ch = cos(t + hh);
            for (int j = 0; j < 7; j++)
#pragma omp simd
                for (int l = 0; l < W; l++) st_[j][l] = s0[j][l] + hh * d1[j][l];
            rhs(&p, sh, ch, st_[0], st_[1], st_[2], st_[3], st_[4], st_[5], st_[6], d2, U, e);
            for (int j = 0; j < 7; j++)
#pragma omp simd
                for (int l = 0; l < W; l++) st_[j][l] = s0[j][l] + hh * d2[j][l];
            rhs(&p, sh, ch, st_[0], st_[1], st_[2], st_[3], st_[4], st_[5], st_[6], d3, U, e);
            for (int j = 0; j < 7; j++)
#pragma omp simd
                for (int l = 0; l < W; l++) st_[j][l] = s0[j][l] + h * d3[j][l];
            rhs(&p, sin(t + h), cos(t + h), st_[0], st_[1], st_[2], st_[3], st_[4], st_[5], st_[6], d4, U, e);
            double g = h / 6.0;
            double bad[W];
#pragma omp simd
            for (int l = 0; l < W; l++) bad[l] = dv[l];
            for (int j = 0; j < 7; j++)
#pragma omp simd
                for (int l = 0; l < W; l++) {
                    st_[j][l] = s0[j][l] + (d1[j][l] + 2.0 * d2[j][l] + 2.0 * d3[j][l] + d4[j][l]) * g;
                    bad[l] = nonfinite_or_big(st_[j][l]) ? 1.0 : bad[l];
                }
            for (int j = 0; j < 7; j++)
#pragma omp simd
                for (int l = 0; l < W; l++) s0[j][l] = bad[l] != 0.0 ? s0[j][l] : st_[j][l];
#pragma omp simd
            for (int l = 0; l < W; l++) dv[l] = bad[l];
        }
        for (int l = 0; l < W; l++) {
            long i = ib * W + l; if (i >= B) break;
            double *o = out + i * 10;
            o[0] = ex2[l]; o[1] = ey2[l]; o[2] = u2[0][l]; o[3] = u2[1][l]; o[4] = u2[2][l];
            o[5] = ess2[l]; o[6] = emax[l]; o[7] = amax[l]; o[8] = dv[l]; o[9] = ks[l];
        }
    }
}
"""

_LIB = {}


def compiler():
    """The C compiler to use (CC, else gcc, else cc), or None."""
    for c in (os.environ.get("CC"), "gcc", "cc"):
        if c and shutil.which(c):
            return c
    return None


def available() -> bool:
    return compiler() is not None


def compiler_version() -> str:
    cc = compiler()
    if cc is None:
        return ""
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError):
        return cc


def build(lanes: int = LANES, fast_math: bool = True):
    """Compile (once per source and flags) and load the kernel; returns the ctypes function.

    Raises RuntimeError when no compiler is found or the build fails.
    """
    key = (lanes, fast_math)
    if key in _LIB:
        return _LIB[key]
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler (gcc or cc) found")
    flags = [f for f in FLAGS if fast_math or f != "-ffast-math"]
    src = SOURCE.replace("LANES", str(int(lanes)), 1)
    tag = hashlib.sha256((src + " ".join(flags) + cc).encode()).hexdigest()[:16]
    folder = os.environ.get("UKJAX_CPEER_DIR") or os.path.join(tempfile.gettempdir(), f"ukjax-cpeer-{os.getuid()}")
    os.makedirs(folder, exist_ok=True)
    so = os.path.join(folder, f"roofline-{tag}.so")
    if not os.path.exists(so):
        c_file = os.path.join(folder, f"roofline-{tag}.c")
        with open(c_file, "w", encoding="utf-8") as f:
            f.write(src)
        tmp = so + f".{os.getpid()}.tmp"
        r = subprocess.run([cc, *flags, "-o", tmp, c_file, "-lm"], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"C build failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}")
        os.replace(tmp, so)  # atomic: concurrent builders each write their own temporary
    lib = ctypes.CDLL(so)
    fn = lib.rollouts
    dp = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    fn.argtypes = [dp, ctypes.c_long, ctypes.c_long, ctypes.c_double, dp]
    fn.restype = None
    _LIB[key] = fn
    return fn


def run(P: np.ndarray, N: int, h: float, lanes: int = LANES, fast_math: bool = True) -> np.ndarray:
    """Run the kernel on P (B, 25) (peers.COLUMNS order); returns out (B, 10) like the numba kernel."""
    P = np.ascontiguousarray(P, dtype=np.float64)
    out = np.zeros((P.shape[0], 10))
    build(lanes, fast_math)(P, P.shape[0], int(N), float(h), out)
    return out


def c_rollouts(params: dict, B: int, T: float = 20.0, dt: float = 1e-3) -> dict:
    """B rollouts with the C kernel, metrics as the other peers (peers._finish). Returns
    {metric: (B,) array}; RuntimeError without a C compiler."""
    N = peers.n_steps(T, dt)
    h = T / N
    out = run(peers.param_matrix(params, B), N, h)
    ks = out[:, 9]
    return peers._finish(out[:, 0], out[:, 1], out[:, 2:5], out[:, 5], out[:, 6], out[:, 7],
                         out[:, 8] > 0, N * h, (N - ks) * h)
