"""All figures (the only module that imports matplotlib; the Agg backend, no display needed)."""
from __future__ import annotations

import os
import stat
import tempfile


def _writable_dir(path: str) -> bool:
    """Whether matplotlib could keep its config or cache in ``path`` (as it checks: created with
    its parents if missing, then a writable folder)."""
    try:
        os.makedirs(path, exist_ok=True)
    except (OSError, ValueError):
        return False
    return os.path.isdir(path) and os.access(path, os.W_OK)


def _quiet_matplotlib_dirs(environ=os.environ) -> None:
    """Give matplotlib a writable config/cache folder before it is imported, so that a read-only
    home, or an XDG_CACHE_HOME / XDG_CONFIG_HOME / MPLCONFIGDIR that is a file, prints nothing:
    matplotlib would make a temporary folder itself, with two warning lines on stderr. Where the
    folder it would use (MPLCONFIGDIR, else $XDG_CONFIG_HOME/matplotlib and
    $XDG_CACHE_HOME/matplotlib, else under ~/.config and ~/.cache) is not writable, MPLCONFIGDIR
    is set to a folder of this user's in the temporary folder (kept, so its font cache is built
    once; a fresh one if that one is not ours alone). The figures do not depend on it."""
    given = environ.get("MPLCONFIGDIR")
    home = os.path.expanduser("~")
    wanted = [given] if given else [
        os.path.join(environ.get("XDG_CONFIG_HOME") or os.path.join(home, ".config"), "matplotlib"),
        os.path.join(environ.get("XDG_CACHE_HOME") or os.path.join(home, ".cache"), "matplotlib")]
    if all(_writable_dir(d) for d in wanted):
        return
    mine = os.path.join(tempfile.gettempdir(), f"ukjax-matplotlib-{os.getuid()}")
    try:
        os.mkdir(mine, 0o700)
    except FileExistsError:
        pass
    except OSError:
        mine = None
    if mine is not None:
        try:  # ours alone: a real folder (no link), this user's, no one else may write in it
            st = os.lstat(mine)
            ok = (stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o022
                  and os.access(mine, os.W_OK))
        except OSError:
            ok = False
        if not ok:
            mine = None
    if mine is None:
        try:
            mine = tempfile.mkdtemp(prefix="ukjax-matplotlib-")
        except OSError:
            return  # no writable temporary folder either: matplotlib says so itself
    environ["MPLCONFIGDIR"] = mine


_quiet_matplotlib_dirs()
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# --- rollouts: simulate and reproduce (report.py) ---
STYLES = {"ideal": dict(color="k", ls=(0, (4, 3)), lw=1.3, zorder=5), "arc": dict(color="tab:red", lw=1.4),
          "pid": dict(color="tab:blue", lw=1.2, alpha=0.9)}
LABELS = {"ideal": "ideal trajectory", "arc": "adaptive robust control", "pid": "PID control"}


def close(fig) -> None:
    """Release a figure (pyplot keeps every open figure alive otherwise)."""
    plt.close(fig)


def _style(name):
    return STYLES.get(name, {}), LABELS.get(name, name)


def path_figure(records, title=""):
    """The robot centre in the plane (paper Figs. 2 and 10). records: {name: record dict}."""
    fig, ax = plt.subplots(figsize=(5.2, 5.0))
    first = next(iter(records.values()))
    for name, rec in records.items():
        st, lb = _style(name)
        ax.plot(rec["q"][:, 0], rec["q"][:, 1], label=lb, **st)
        ax.plot(rec["q"][0, 0], rec["q"][0, 1], "o", color=st.get("color"), ms=4)
    st, lb = _style("ideal")  # drawn last, dashed on top: the robots' paths hide it otherwise
    ax.plot(first["x_d"][:, 0], first["x_d"][:, 1], label=lb, **st)
    ax.plot(first["x_d"][0, 0], first["x_d"][0, 1], "s", color="k", ms=4, zorder=6, label="start of the ideal path")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "Trajectory of the robot centre")
    return fig


def axis_figure(records, axis, zoom=(8.0, 10.0), title="", name=None):
    """X(t) or Y(t) against the ideal (paper Figs. 3-4, 11-12), with a zoomed inset.

    Args: records {name: record}; axis 0 (X) or 1 (Y); zoom (t0, t1) window of the inset [s];
    name: the coordinate's name on the axis (default X or Y).
    """
    first = next(iter(records.values()))
    t = first["t"]
    with_zoom = bool(zoom) and t[-1] > zoom[1]
    if with_zoom:  # the zoom is a panel of its own, beside the curve rather than over it
        fig, (ax, ins) = plt.subplots(1, 2, figsize=(8.4, 3.8), gridspec_kw=dict(width_ratios=(3, 1)))
    else:
        fig, ax = plt.subplots(figsize=(6.4, 3.8))
    series = [(n, r["t"], r["q"][:, axis]) for n, r in records.items()] + [("ideal", t, first["x_d"][:, axis])]
    for name, tt, v in series:
        st, lb = _style(name)
        ax.plot(tt, v, label=lb, **st)
    name = name or "XY"[axis]
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{name} [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title(title or f"{name}-axis trajectory of the centre point")
    if with_zoom:
        for nm, tt, v in series:
            st, _ = _style(nm)
            sel = (tt >= zoom[0]) & (tt <= zoom[1])
            ins.plot(tt[sel], v[sel], **st)
        ins.set_title(f"zoom, t = {zoom[0]:g}-{zoom[1]:g} s", fontsize=10)
        ins.set_xlabel("t [s]")
        ins.tick_params(labelsize=10)
        ins.grid(alpha=0.3)
        ax.axvspan(zoom[0], zoom[1], color="0.9", zorder=0)
        fig.tight_layout()
    return fig


def voltage_figure(records, title="", U_max=None, inputs=("A", "B", "C"), unit="V"):
    """Wheel voltages U_A, U_B, U_C over time (paper Fig. 5), one panel per wheel; a finite
    U_max [V] is drawn as dashed lines at +-U_max. inputs, unit: another system's inputs."""
    fig, axes = plt.subplots(len(inputs), 1, figsize=(6.4, 2.0 * len(inputs)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    limit = U_max is not None and np.isfinite(U_max)
    for i, ax in enumerate(axes):
        for name, rec in records.items():
            st, lb = _style(name)
            ax.plot(rec["t"], rec["U"][:, i], label=lb, **st)
        if limit:
            for sgn in (1, -1):
                ax.axhline(sgn * U_max, color="k", ls="--", lw=0.8,
                           label=f"$\\pm U_{{max}}$ = {U_max:g} {unit}" if (i, sgn) == (0, 1) else None)
        ax.set_ylabel(f"$U_{{{inputs[i]}}}$ [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title or "Control input (wheel voltages)")
    return fig


def _run_label(name, m):
    """A run's legend label: its name, its U_tv and its flags (chattering, lost) from its metrics."""
    if not m:
        return name
    bits = [f"$U_{{tv}}$ = {m['U_tv']:.3g} V/s"] if "U_tv" in m else []
    bits += [flag for flag in ("chattering", "lost") if m.get(flag)]
    return f"{name}: " + ", ".join(bits) if bits else name


def limited_voltage_figure(records, U_max, title="", zoom=(10.0, 10.25), panels=None, Tc=None, delay=None,
                           metrics=None):
    """Wheel A's applied voltage for several runs against the limit +-U_max: one row of panels
    per group of runs (the whole run, and beside it a zoom in which the zero-order holds are
    visible), +-U_max drawn dashed in each.

    Args: records {name: record}; U_max [V]; title: the figure title's start, followed by U_max
    and, when given, Tc [s] and delay [samples]; zoom (t0, t1) [s] (moved inside a shorter run);
    panels {panel title: [names in records]} (None: all runs in one row); metrics {name: metrics}
    (optional): the legend gives a run's U_tv and says whether it is chattering or lost.
    """
    if panels is None:
        panels = {"": list(records)}
    metrics = metrics or {}
    fig, axes = plt.subplots(len(panels), 2, figsize=(10.0, 0.6 + 2.9 * len(panels)), squeeze=False,
                             gridspec_kw=dict(width_ratios=(2.2, 1)), layout="constrained")
    t_end = min(float(np.asarray(r["t"])[-1]) for r in records.values())
    if zoom[1] > t_end:  # a short run: the same width of zoom, in the middle of the run
        width = min(zoom[1] - zoom[0], t_end / 2)
        zoom = (t_end / 2, t_end / 2 + width)
    colour = {name: f"C{i}" for i, name in enumerate(records)}
    for (panel, names), (full, ins) in zip(panels.items(), axes):
        for ax, window in ((full, None), (ins, zoom)):
            for name in names:
                rec = records[name]
                t, u = np.asarray(rec["t"]), np.asarray(rec["U"])[:, 0]
                if window is not None:
                    keep = (t >= window[0]) & (t <= window[1])
                    t, u = t[keep], u[keep]
                ax.step(t, u, where="post", lw=0.8 if window is None else 1.2, alpha=0.85, color=colour[name],
                        label=_run_label(name, metrics.get(name)))
            for sgn in (1, -1):
                ax.axhline(sgn * U_max, color="k", ls="--", lw=1.0,
                           label=rf"$\pm U_{{\max}}$ = $\pm${U_max:g} V" if sgn == 1 else None)
            ax.set_ylabel(r"$U_A$ [V]")
            ax.grid(alpha=0.3)
        full.set_title(f"{panel}: whole run" if panel else "whole run", fontsize=10)
        ins.set_title(f"{panel}: zoom, the held voltages" if panel else "zoom, the held voltages", fontsize=10)
        full.set_xlabel("t [s]")
        ins.set_xlabel(f"t [s] ({zoom[0]:g} to {zoom[1]:g} s)")
        full.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), fontsize=8, ncol=2, frameon=False)
    head = [rf"$U_{{\max}}$ = {U_max:g} V"]
    if Tc is not None:
        head.append(f"Tc = {Tc * 1e3:g} ms")
    if delay is not None:
        head.append(f"delay {delay} sample" + ("" if delay == 1 else "s"))
    fig.suptitle(f"{title or 'wheel A voltage'}: " + ", ".join(head), fontsize=11)
    return fig


def error_figure(records, title="", t_s=None):
    """Tracking error ||e(t)|| (paper Figs. 6 and 13): linear scale and log scale panels."""
    fig, axes = plt.subplots(1, 2, figsize=(9.6, 3.6))
    for name, rec in records.items():
        st, lb = _style(name)
        en = np.linalg.norm(rec["e"], axis=1)
        axes[0].plot(rec["t"], en, label=lb, **st)
        axes[1].semilogy(rec["t"], np.maximum(en, 1e-12), label=lb, **st)
    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.set_ylabel(r"$\|e(t)\|$ [m]")
        ax.grid(alpha=0.3)
        if t_s is not None:  # e_max and e_ss_rms are taken after t_s: say so on the line
            ax.axvline(t_s, color="0.35", lw=1.0, ls=":",
                       label=f"$t_s$ = {t_s:g} s (e_max, e_ss_rms after it)")
            ax.annotate(f"$t_s$ = {t_s:g} s", xy=(t_s, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(3, -12), textcoords="offset points", fontsize=8, color="0.25")
    axes[0].legend(fontsize=8)
    axes[0].set_title(title or "Tracking error")
    axes[1].set_title("same, log scale")
    fig.tight_layout()
    return fig


def alpha_figure(rec, title=""):
    """The adaptive parameter alpha_tilde(t) (paper Fig. 7): title, axis and legend say alpha-tilde."""
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    a = rec["alpha"]
    for j in range(a.shape[1]):
        ax.plot(rec["t"], a[:, j], color="tab:red" if a.shape[1] == 1 else None,
                label=r"$\tilde\alpha$" if a.shape[1] == 1 else f"$\\tilde\\alpha_{j + 1}$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\tilde\alpha$ [-]")
    ax.grid(alpha=0.3)
    if a.shape[1] > 1:
        ax.legend(fontsize=8)
    ax.set_title(title or r"Adaptive parameter $\tilde\alpha(t)$")
    return fig

# --- sweep heatmaps (app/sweep.py; panel data from ukjax.sweep.heatmap_panels) ---
def _cell_edges(v, log):
    """Cell boundaries around grid values v (geometric midpoints on a log axis)."""
    v = np.asarray(v, float)
    if v.size == 1:
        return np.array([v[0] / 1.5, v[0] * 1.5]) if log else np.array([v[0] - 0.5, v[0] + 0.5])
    w = np.log(v) if log else v
    mid = 0.5 * (w[1:] + w[:-1])
    e = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
    return np.exp(e) if log else e


#: metres in the unit that reads best for a map's largest value
_LENGTH_UNITS = ((0.5, 1.0, "m"), (5e-4, 1e3, "mm"), (0.0, 1e6, r"$\mu$m"))


def _display_unit(p, fin):
    """(factor, label) of a panel: lengths in m, mm or um by the largest value; else as given."""
    if p.get("unit") != "m" or not fin.size:
        return 1.0, p["label"]
    big = float(np.max(np.abs(fin)))
    for lo, factor, unit in _LENGTH_UNITS:
        if big >= lo:
            return factor, f"{p.get('name', p['label'].split(' [')[0])} [{unit}]"
    return 1.0, p["label"]  # pragma: no cover


def _plain(v, _pos=None):
    """A tick label without scientific notation where it stays short (0.001 .. 99999)."""
    if v == 0:
        return "0"
    if 1e-3 <= abs(v) < 1e5:
        for digits in (4, 6):
            text = f"{v:.{digits}g}"
            if "e" not in text:
                return text
    exp = int(np.floor(np.log10(abs(v))))
    man = v / 10.0 ** exp
    return f"$10^{{{exp}}}$" if np.isclose(man, 1) else f"${man:.2g}\\times10^{{{exp}}}$"


def _short(label):
    """'eps ($\\varepsilon$) [-]' -> '$\\varepsilon$'; '$k_a$ [-]' -> '$k_a$'."""
    head = label.split(" [")[0]
    return head.split(" (", 1)[1].rstrip(")") if " ($" in head else head


def _log_ticks(lo, hi):
    """Readable ticks for a log range [lo, hi] (lo > 0): decades over wide ranges, 1-2-5 over a
    few decades, and plain evenly spaced values when the range is short."""
    from matplotlib.ticker import LogLocator, MaxNLocator
    decades = np.log10(hi / lo)
    if decades < 1.0:
        t = MaxNLocator(5).tick_values(lo, hi)
    elif decades <= 3.0:
        t = LogLocator(10, subs=(1.0, 2.0, 5.0)).tick_values(lo, hi)
    else:
        t = LogLocator(10, subs=(1.0,), numticks=8).tick_values(lo, hi)
    t = np.asarray([v for v in t if lo * (1 - 1e-9) <= v <= hi * (1 + 1e-9)])
    if t.size < 2:  # a very short range: its ends
        return np.array([lo, hi])
    # the ends get a label of their own when the nearest tick is far from them (more than a
    # fifth of the bar away), so the bar never starts or ends unlabelled
    span = np.log10(hi / lo)
    if np.log10(t[0] / lo) > 0.2 * span:
        t = np.concatenate([[lo], t])
    if np.log10(hi / t[-1]) > 0.2 * span:
        t = np.concatenate([t, [hi]])
    return t


#: a colour map whose values spread by less than this fraction of their largest is labelled
#: with its spread: full colour over a few percent would read as a large effect
NARROW_SPREAD = 0.05


def spread_note(values) -> str:
    """'' or, for positive values spreading by less than NARROW_SPREAD of the largest, a note
    such as 'spread only 2.2% of the max' (for the colour bar's label)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size < 2 or v.min() <= 0:
        return ""
    spread = (v.max() - v.min()) / v.max()
    return f"spread only {100 * spread:.2g}% of the max" if 0 < spread < NARROW_SPREAD else ""


def _grid_ticks(axis, values, log):
    """Ticks of a heatmap's grid axis: at the grid values when they are few (<= 8) or on a
    short log range (< 2 decades), thinned to at most 7 labels; decades on longer log ranges;
    never matplotlib's minor-tick labels that run together on a short log axis."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter, NullLocator
    v = np.asarray(values, float)
    if log and v.size > 1 and np.log10(v.max() / v.min()) >= 2.0:
        axis.set_major_locator(LogLocator(10, numticks=12))
        axis.set_major_formatter(FuncFormatter(_plain))
        axis.set_minor_locator(LogLocator(10, subs=np.arange(2, 10) * 1.0, numticks=12))
        axis.set_minor_formatter(NullFormatter())
    elif log or v.size <= 8:
        step = int(np.ceil(v.size / 7))
        axis.set_major_locator(FixedLocator(v[::step]))
        axis.set_major_formatter(FuncFormatter(_plain))
        axis.set_minor_locator(NullLocator())
        axis.set_minor_formatter(NullFormatter())


def sweep_heatmaps(panels, x, y, xlabel, ylabel, xlog=False, ylog=False, title=""):
    """Heatmaps of sweep results, one panel per dict in ``panels`` (ukjax.sweep.heatmap_panels).

    Each panel: values (len(y), len(x)) with NaN where every rollout of the cell diverged,
    n_diverged and n_total per cell, a colourbar label, and signed (a derivative: diverging
    colour map centred on 0); optional: name, unit (a length in m is shown in m, mm or um by
    its largest value), title, log_colour, masked (hatched cells), mask (its text), best
    ((row, column), marked with a star, with how), mark ({x, y, label}, a ring).
    Cells whose rollouts all diverged are grey with a black x; cells where only some diverged
    carry a small black dot (those rollouts are left out of the cell). Colour scale: log for
    log_colour panels whose values are all > 0, and for any positive quantity spanning more than
    a factor 20; linear otherwise. One or two panels sit in a row; three or more in two columns.
    """
    from matplotlib.colors import LogNorm, SymLogNorm, TwoSlopeNorm
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator
    n = len(panels)
    ncol = n if n <= 2 else 2
    nrow = int(np.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.3 * nrow + 0.5), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    xe, ye = _cell_edges(x, xlog), _cell_edges(y, ylog)
    xv, yv = np.asarray(x, float), np.asarray(y, float)
    xc, yc = np.meshgrid(xv, yv)
    handles = {}
    for ax, p in zip(axes.ravel(), panels):
        raw = np.asarray(p["values"], float)
        factor, label = _display_unit(p, raw[np.isfinite(raw)])
        v = raw * factor
        fin = v[np.isfinite(v)]
        norm, cmap, log_c = None, "viridis", False
        if p.get("signed") and fin.size:
            lim = float(np.max(np.abs(fin))) or 1.0
            small = fin[fin != 0]
            lin = float(np.min(np.abs(small))) if small.size else lim
            norm = SymLogNorm(linthresh=max(lin, lim * 1e-4), vmin=-lim, vmax=lim) if lim / max(lin, 1e-300) > 100 \
                else TwoSlopeNorm(0.0, -lim, lim)
            cmap = "RdBu_r"
        elif fin.size and fin.min() > 0 and (p.get("log_colour") or fin.max() / fin.min() > 20):
            lo, hi = float(fin.min()), float(fin.max())
            if hi <= lo:
                lo, hi = lo / 1.01, hi * 1.01
            norm, log_c = LogNorm(lo, hi), True
        cm = plt.get_cmap(cmap).with_extremes(bad="0.8")
        mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(v), cmap=cm, norm=norm, shading="flat")
        note = "" if p.get("signed") else spread_note(fin)
        cb = fig.colorbar(mesh, ax=ax, label=label + (f"\n({note})" if note else ""))
        if log_c:  # readable ticks on any log range, no run-together minor labels
            cb.ax.yaxis.set_major_locator(FixedLocator(_log_ticks(norm.vmin, norm.vmax)))
            cb.ax.yaxis.set_major_formatter(FuncFormatter(_plain))
            cb.ax.yaxis.set_minor_locator(NullLocator())
        nd, nt = np.asarray(p["n_diverged"]), np.asarray(p["n_total"])
        allbad, somebad = (nd == nt) & (nt > 0), (nd > 0) & (nd < nt)
        if allbad.any():
            ax.plot(xc[allbad], yc[allbad], "x", color="k", ms=7, mew=1.5, ls="none")
            handles["x"] = Line2D([], [], marker="x", color="k", ms=7, mew=1.5, ls="none",
                                  label="all rollouts diverged")
        if somebad.any():
            ax.plot(xc[somebad], yc[somebad], ".", color="k", ms=4, ls="none")
            handles["."] = Line2D([], [], marker=".", color="k", ms=4, ls="none",
                                  label="some rollouts diverged (excluded)")
        masked = p.get("masked")
        if masked is not None:
            hide = np.asarray(masked, bool) & ~allbad
            for i, j in zip(*np.nonzero(hide)):  # white hatches on dark cells, black on light ones
                r, g, b, _ = cm(mesh.norm(v[i, j])) if np.isfinite(v[i, j]) else (0.8, 0.8, 0.8, 1)
                ink = "k" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "w"
                ax.add_patch(Rectangle((xe[j], ye[i]), xe[j + 1] - xe[j], ye[i + 1] - ye[i], fill=False,
                                       hatch="///", edgecolor=ink, lw=0.0, zorder=3))
            handles["mask"] = Patch(facecolor="0.55", edgecolor="w", hatch="///",
                                    label=f"masked: {p.get('mask') or 'mask'}")
        sub = p.get("title") or ""
        if p.get("best") is not None:
            i, j = p["best"]
            ax.plot(xv[j], yv[i], "*", color="w", mec="k", mew=1.0, ms=15, ls="none", zorder=6)
            handles["best"] = Line2D([], [], marker="*", color="w", mec="k", mew=1.0, ms=13, ls="none",
                                     label="best cell" + (" the mask leaves" if masked is not None else ""))
            unit = label.rsplit("[", 1)[1].rstrip("]") if label.endswith("]") else "-"
            unit = "" if unit == "-" else " " + unit
            sub += (f"\n{p['how']} {_plain(v[i, j])}{unit} at {_short(xlabel)} = {_plain(xv[j])}, "
                    f"{_short(ylabel)} = {_plain(yv[i])}")
        elif p.get("how"):
            sub += f"\nno cell left by the mask ({p.get('mask')})"
        mark = p.get("mark")
        if mark:
            ax.plot(mark["x"], mark["y"], "o", mfc="none", mec="tab:red", mew=2.0, ms=13, ls="none", zorder=7)
            ax.plot(mark["x"], mark["y"], "+", color="tab:red", mew=1.5, ms=8, ls="none", zorder=7)
            handles["mark"] = Line2D([], [], marker="o", mfc="none", mec="tab:red", mew=2.0, ms=11, ls="none",
                                     label=mark["label"])
        if sub:
            ax.set_title(sub, fontsize=10)
        if xlog:
            ax.set_xscale("log")
        if ylog:
            ax.set_yscale("log")
        _grid_ticks(ax.xaxis, xv, xlog)
        _grid_ticks(ax.yaxis, yv, ylog)
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
    if title:
        fig.suptitle(title, fontsize=11)
    bottom = 0.0
    h = list(handles.values())
    spare = axes.ravel()[n:]
    if h and spare.size:  # one legend, in an empty slot of the grid
        spare[0].set_visible(True)
        spare[0].axis("off")
        spare[0].legend(handles=h, loc="center", fontsize=9, frameon=False)
    elif h:  # one legend below the panels, so that no cell is hidden
        fig.legend(handles=h, loc="lower center", ncol=min(len(h), 3), fontsize=8, frameon=False)
        bottom = (0.06 if len(h) <= 3 else 0.11) / nrow
    fig.tight_layout(rect=(0, bottom, 1, 1))
    return fig


# --- tuning (tune.py) ---
def tune_loss_figure(step, objective, skipped, best_step, title=""):
    """Training objective per optimiser step (loss.png): skipped steps marked, best step circled."""
    step, J, skipped = np.asarray(step), np.asarray(objective, float), np.asarray(skipped, bool)
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ok = ~skipped & np.isfinite(J)
    ax.plot(step[ok], J[ok], "-", color="tab:red", lw=1.4, marker="." if ok.sum() < 40 else None,
            label="objective J (training)")
    if skipped.any():
        ax.plot(step[skipped], np.where(np.isfinite(J[skipped]), J[skipped], np.nanmax(J[ok]) if ok.any() else 1.0),
                "x", color="k", label="skipped (unusable gradient)")
    b = np.flatnonzero(step == best_step)
    if b.size:
        ax.plot(step[b], J[b], "o", mfc="none", mec="tab:blue", ms=9, label=f"best (step {best_step})")
    if ok.any() and np.all(J[ok] > 0) and J[ok].max() / J[ok].min() > 5:
        ax.set_yscale("log")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("J [-]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title or "Tuning: objective per step")
    fig.tight_layout()
    return fig


def tune_comparison_figure(rows, title=""):
    """Grouped bars of the objective J (and its parts) for several tuned/untuned runs.

    rows: list of (label, metrics dict) pairs, e.g. untuned ARC, tuned ARC, tuned PID per trajectory.
    """
    keys = [("objective", "J [-]", True), ("e_rms", "e RMS [m]", True), ("e_ss_rms", "e_ss RMS [m]", True),
            ("U_rms", "U RMS [V]", False)]
    fig, axes = plt.subplots(1, len(keys), figsize=(3.0 * len(keys), 3.6))
    labels = [r[0] for r in rows]
    x = np.arange(len(rows))
    palette = {("arc", "default"): "#f4a6a6", ("arc", "tuned"): "tab:red",
               ("pid", "default"): "#a6c8f4", ("pid", "tuned"): "tab:blue"}

    def color(label):
        lo = label.lower()
        ctrl = next((c for c in ("pid", "arc") if c in lo), None)
        if ctrl is None:  # another registered controller: grey, light before tuning
            return "0.35" if "tuned" in lo else "0.75"
        return palette[(ctrl, "tuned" if "tuned" in lo else "default")]
    colors = [color(lb) for lb in labels]
    for ax, (k, lab, logy) in zip(axes, keys):
        if k == "U_rms":
            v = [np.sqrt(np.mean([m[w] ** 2 for w in m if w.startswith("U_") and w.endswith("_rms") and w != "U_rms"]))
                 for _, m in rows]
        else:
            v = [m[k] for _, m in rows]
        ax.bar(x, v, color=colors)
        ax.set_xticks(x, labels, rotation=60, ha="right", fontsize=7)
        ax.set_title(lab, fontsize=9)
        if logy:
            ax.set_yscale("log")
        ax.grid(alpha=0.3, axis="y", which="both")
    fig.suptitle(title or "Tuned ARC vs tuned PID (same objective)")
    fig.tight_layout()
    return fig

# --- benchmarks (bench.py) ---
def bench_scaling_figure(batch, horizon, title=""):
    """Rollout-steps/s against batch size and against horizon, one line per implementation.

    Args: batch, horizon: the 'batch_scaling' and 'horizon_scaling' entries of bench results.json.
    """
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    names = list(dict.fromkeys(list(batch["impls"]) + list(horizon["impls"])))
    colour = {n: f"C{i % 10}" for i, n in enumerate(names)}  # one colour per implementation, both panels
    for ax, data, key, xlabel in ((a1, batch, "sizes", "rollouts in the batch B"),
                                  (a2, horizon, "horizons", "simulated time T [s]")):
        x = np.asarray(data[key], float)
        for name, d in data["impls"].items():
            y = np.array([np.nan if v is None else v for v in d["steps_per_s"]], float)
            ls = "-" if name.startswith("ukjax") else "--"
            lw = 1.8 if name.startswith("ukjax") else 1.2
            ax.plot(x, y, ls, marker="o", ms=3.5, lw=lw, color=colour[name], label=name)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("rollout-steps / s")
        ax.grid(alpha=0.3, which="both")
    a1.set_title(f"batch-size scaling (T = {batch['T']:g} s)")
    a2.set_title(f"horizon scaling (B = {horizon['B']})")
    a1.legend(fontsize=7, loc="lower right")
    a2.legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


# --- run comparison (app/compare.py) ---
#: compare.png draws every wheel's voltage for up to this many runs, one line per run beyond
COMPARE_WHEELS_UP_TO = 2


def compare_figure(runs, title=""):
    """Several runs overlaid (compare.png): the path, ||e(t)|| (log), the wheel voltages, alpha(t).

    runs: list of (label, record) with record keys t, q, e, U, x_d and optionally alpha. One colour
    per run; the wheels A, B, C are solid, dashed and dotted; each run's ideal path is dashed black.
    """
    fig, axes = plt.subplots(2, 2, figsize=(11.0, 8.0))
    (ap, ae), (au, aa) = axes
    if not runs:  # e.g. a tune horizon of one step records nothing
        ap.text(0.5, 0.5, "no recorded trajectory (horizon too short)", ha="center", transform=ap.transAxes)
        if title:
            fig.suptitle(title)
        return fig
    colours = [f"C{i % 10}" for i in range(len(runs))]
    ideal_drawn = []
    wheels = len(runs) <= COMPARE_WHEELS_UP_TO  # few runs: each wheel; more: one line per run
    for (label, rec), c in zip(runs, colours):
        ap.plot(rec["q"][:, 0], rec["q"][:, 1], color=c, lw=1.3, label=label)
        ap.plot(rec["q"][0, 0], rec["q"][0, 1], "o", color=c, ms=4)
        en = np.linalg.norm(rec["e"], axis=1)
        ae.semilogy(rec["t"], np.maximum(en, 1e-12), color=c, lw=1.2, label=label)
        U = np.asarray(rec["U"])
        peak = f" (peak {np.max(np.abs(U)):.3g} V)" if U.size else ""
        if wheels:
            k = U.shape[1]  # the omni robot's wheels A, B, C; another system's inputs 1..k
            for i in range(k):
                au.plot(rec["t"], U[:, i], color=c, ls=("-", "--", ":", "-.")[i % 4], lw=1.0,
                        label=f"{label}: $U_{'ABC'[i] if k == 3 else i + 1}$" + (peak if i == 0 else ""))
        else:
            au.plot(rec["t"], np.max(np.abs(U), axis=1), color=c, lw=1.0, label=label + peak)
        a = rec.get("alpha")
        if a is not None and np.size(a):
            a = np.asarray(a).reshape(len(rec["t"]), -1)
            for j in range(a.shape[1]):
                aa.plot(rec["t"], a[:, j], color=c, lw=1.2, ls=("-", "--", ":")[j % 3],
                        label=label if a.shape[1] == 1 else f"{label}: $\\tilde\\alpha_{j + 1}$")
    for label, rec in runs:  # the ideal paths on top (dashed), once per distinct path
        xd = np.asarray(rec["x_d"])
        if any(xd.shape == d.shape and np.allclose(xd, d) for d in ideal_drawn):
            continue
        ideal_drawn.append(xd)
        if xd.shape[1] < 2:  # a tracked output of one component (the carts): no path in the plane
            continue
        ap.plot(xd[:, 0], xd[:, 1], color="k", ls="--", lw=1.0, zorder=5,
                label="ideal" if len(ideal_drawn) == 1 else None)
    ap.set_xlabel("X [m]")
    ap.set_ylabel("Y [m]")
    ap.set_aspect("equal", adjustable="datalim")
    ap.set_title("path of the robot centre")
    ae.set_xlabel("t [s]")
    ae.set_ylabel(r"$\|e(t)\|$ [m]")
    ae.set_title("tracking error")
    allU = np.abs(np.concatenate([np.asarray(r["U"]).ravel() for _, r in runs]))
    lim = 1.5 * max(np.percentile(allU, 99), 1e-9) if allU.size else 1.0
    clipped = bool(allU.size and allU.max() > lim)
    if clipped:  # start-up spikes would flatten the rest: clip (the legend gives each run's peak)
        au.set_ylim(-lim if wheels else 0.0, lim)
    au.set_xlabel("t [s]")
    if wheels:
        au.set_ylabel("wheel voltage [V]")
        au.set_title("wheel voltages (A solid, B dashed, C dotted)" + (", axis clipped" if clipped else ""))
    else:
        au.set_ylabel(r"$\max_i |U_i(t)|$ [V]")
        au.set_title("largest wheel voltage of each run" + (", axis clipped" if clipped else ""))
    aa.set_xlabel("t [s]")
    aa.set_ylabel(r"$\tilde\alpha$ [-]")
    aa.set_title(r"adaptive parameter $\tilde\alpha(t)$ (PID: constant)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    for ax in (ap, ae, aa):
        ax.legend(fontsize=7)
    au.legend(fontsize=6, ncol=max(1, len(runs)) if wheels else 1)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


# --- Pareto fronts (ukjax front, issue 32) ---

def front_figure(fronts, objectives, marks=(), title=""):
    """Fronts in objective space (front.png; compare.png of front folders). fronts: [(label,
    values (n, M), point ids, knee id or None)]; marks: [(label, values (M,), position)] (reference
    gain sets: default, paper's, tune's). Two objectives: one panel; three: the three pairs.
    An axis is logarithmic when its values are positive and span more than a factor 10."""
    M = len(objectives)
    pairs = [(0, 1)] if M == 2 else [(0, 1), (0, 2), (1, 2)]
    fig, axes = plt.subplots(1, len(pairs), figsize=(6.4 if M == 2 else 14.0, 4.6), squeeze=False)
    colours = ["tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown"]
    symbols = ["s", "D", "^", "v", "P", "X"]
    every = [np.asarray(v, float).reshape(-1, M) for _, v, _, _ in fronts] + \
            [np.asarray(v, float).reshape(1, M) for _, v, _ in marks]
    allv = np.concatenate(every) if every else np.zeros((0, M))
    for ax, (a, b) in zip(axes[0], pairs):
        for k, (label, v, ids, knee) in enumerate(fronts):
            v = np.asarray(v, float).reshape(-1, M)
            c = colours[k % len(colours)]
            o = np.argsort(v[:, a], kind="stable")
            ax.plot(v[o, a], v[o, b], "-o" if M == 2 else "o", color=c, ms=4, lw=1.0, label=f"{label} ({len(v)} points)")
            if knee in list(ids):
                i = list(ids).index(knee)
                ax.plot(v[i, a], v[i, b], "*", color=c, mec="k", ms=14, zorder=6, label=f"knee {knee}")
            if len(fronts) == 1 and len(v) <= 24:
                for pid, x, y in zip(ids, v[:, a], v[:, b]):
                    ax.annotate(pid, (x, y), textcoords="offset points", xytext=(4, 3), fontsize=6, color="0.3")
        for k, (label, v, pos) in enumerate(marks):
            v = np.asarray(v, float)
            ax.plot(v[a], v[b], symbols[k % len(symbols)], color="k", mfc="none" if pos == "excluded" else "0.6",
                    ms=8, zorder=7, label=f"{label}: {pos}")
        for axis, j in ((ax.set_xscale, a), (ax.set_yscale, b)):
            col = allv[:, j][np.isfinite(allv[:, j])]
            if col.size and np.all(col > 0) and col.max() / col.min() > 10:
                axis("log")
        ax.set_xlabel(objectives[a])
        ax.set_ylabel(objectives[b])
        ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(title or "Pareto front", fontsize=10)
    fig.tight_layout()
    return fig
