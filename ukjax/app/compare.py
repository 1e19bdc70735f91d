"""The `ukjax compare` command: overlay runs and tabulate their metrics and differing settings.

A simulate folder (metrics.json + trajectory.npz) is one run. A tune folder (gains.json +
summary.json, no trajectory stored) is two runs, before and after, simulated here from its
settings and gains. Writes compare.png, compare.md and compare.csv into --out.

`ukjax tune` writes the same three files for its own before and after (tune_report_runs,
write_files), from the rollouts it has already run.
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os

import numpy as np

from . import files


def _read_json(path):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except OSError as err:
        raise ValueError(f"cannot read {path}: {err.strerror or err}") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON: {err.msg} (line {err.lineno})") from None


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _settings(config: dict) -> dict:
    """metrics.json's config, flat: hardware.* keys and the parameters by name (null U_max: inf),
    without the gains the run's controller never reads (an ARC gain of a PID run, and the other
    way round: they are left empty in the "settings that differ" table, not shown as if used)."""
    from ..params import unused_params
    settings = _flatten({k: v for k, v in config.items() if k != "params"})
    params = config.get("params") or {}
    unused = set(unused_params(config["controller"], params)) if config.get("controller") else set()
    settings.update({k: (math.inf if v is None and k == "U_max" else v)
                     for k, v in params.items() if k not in unused})
    return settings


def load_simulate(folder):
    """(metrics, flat settings, record) of a `ukjax simulate` folder."""
    m = _read_json(os.path.join(folder, "metrics.json"))
    if not isinstance(m, dict) or "config" not in m:
        raise ValueError(f"{folder}/metrics.json has no 'config': not written by ukjax simulate")
    settings = _settings(m.pop("config"))
    try:
        with np.load(os.path.join(folder, "trajectory.npz"), allow_pickle=False) as z:
            rec = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot read {folder}/trajectory.npz: {err}") from None
    for k in ("t", "q", "e", "U", "x_d"):
        if k not in rec:
            raise ValueError(f"{folder}/trajectory.npz has no {k!r}")
    return m, settings, rec


def _tune_runs(folder):
    """Before and after of a tune folder, simulated from gains.json (after) and the same values
    with run.json's "start" gains (before); the held-out J of summary.json is added."""
    import dataclasses

    from ..sim import Config, simulate
    from . import common
    gains_path = os.path.join(folder, "gains.json")
    gains = _read_json(gains_path)
    run = _read_json(os.path.join(folder, "run.json"))
    summary = _read_json(os.path.join(folder, "summary.json"))
    trajectory = gains.get("trajectory") or run.get("trajectory") or "circle"
    T, dt = float(gains.get("T", run.get("T", 20.0))), gains.get("dt", run.get("dt"))
    start = run.get("start") or {}
    hw = common.resolve_hardware(gains_path)
    out = []
    for tag, sets in (("before", [f"{k}={float(v)!r}" for k, v in start.items()]), ("after", None)):
        ctrl, p = common.resolve_run("compare", trajectory, None, gains_path, sets)
        cfg = Config(trajectory=trajectory, controller=ctrl, T=T, dt=dt)
        cfg = dataclasses.replace(cfg, record_every=max(1, int(round(0.01 / cfg.dt))), **hw)
        res = simulate(cfg, p)
        metrics = {k: _plain(v) for k, v in res.metrics.items()}
        held = (summary.get(tag) or {}).get("held_out") or {}
        if isinstance(held, dict) and "objective" in held:
            metrics["objective_held_out"] = float(held["objective"])
        from .report import config_dict
        settings = _settings(config_dict(cfg, p))
        out.append((tag, metrics, settings, {k: np.asarray(v) for k, v in res.record.items()}))
    return out


def _plain(v):
    return bool(v) if isinstance(v, (bool, np.bool_)) else float(v)


def tune_report_runs(rep, cfg):
    """[(label, metrics, settings, record)] for a tune run's before and after, from its
    ukjax.tune.TuneReport and Config: the nominal metrics (plus the held-out J as
    objective_held_out) and rollouts the tuner recorded, as load_runs gives for a tune folder."""
    from .report import config_dict
    out = []
    for tag, ev, p in (("before", rep.before, rep.base), ("after", rep.after, rep.params)):
        metrics = {k: _plain(v) for k, v in ev.nominal.items()}
        if isinstance(ev.held_out, dict) and "objective" in ev.held_out:
            metrics["objective_held_out"] = float(ev.held_out["objective"])
        rec = None if ev.record is None else {k: np.asarray(v) for k, v in ev.record.items()}
        out.append((tag, metrics, _settings(config_dict(cfg, p)), rec))
    return out


def write_files(folder, runs, title="", heading=None):
    """compare.png, compare.csv and compare.md of ``runs`` ([(label, metrics, settings, record)];
    a run whose record is None is left out of the figure) in ``folder``; returns their paths.
    heading: compare.md's first line (default: "Run comparison")."""
    from . import plots
    fig = plots.compare_figure([(lb, rec) for lb, _, _, rec in runs if rec is not None],
                               title=title or "ukjax compare: " + ", ".join(lb for lb, *_ in runs))
    paths = [os.path.join(folder, n) for n in ("compare.png", "compare.csv", "compare.md")]
    files.save_figure(fig, paths[0], crop=False)  # compare_figure lays itself out
    files.write_text(paths[1], compare_csv(runs))
    files.write_text(paths[2], compare_markdown(runs, **({"heading": heading} if heading else {})))
    return paths


def load_runs(folders, labels=None):
    """[(label, metrics, settings, record)] for the folders (a tune folder gives two runs)."""
    if labels is not None:
        labels = [s.strip() for s in labels.split(",")] if isinstance(labels, str) else list(labels)
        if len(labels) != len(folders) or not all(labels):
            raise ValueError(f"--labels needs {len(folders)} non-empty names, got {len(labels)}")
        twice = [lb for i, lb in enumerate(labels) if lb in labels[:i]]
        if twice:
            raise ValueError(f"--labels must be distinct: {twice[0]!r} is given twice "
                             "(each label names one run in compare.csv, compare.md and the figure)")
    else:
        labels = [os.path.basename(os.path.normpath(f)) or f for f in folders]
        seen = {}
        for i, lb in enumerate(labels):  # two folders of the same name: number them
            if labels.count(lb) > 1:
                seen[lb] = seen.get(lb, 0) + 1
                labels[i] = f"{lb}#{seen[lb]}"
    runs = []
    for folder, label in zip(folders, labels):
        if not os.path.isdir(folder):
            raise ValueError(f"{folder} is not a folder")
        has = set(os.listdir(folder))
        if {"metrics.json", "trajectory.npz"} <= has:
            m, s, rec = load_simulate(folder)
            runs.append((label, m, s, rec))
        elif {"gains.json", "summary.json", "run.json"} <= has:
            for tag, m, s, rec in _tune_runs(folder):
                runs.append((f"{label} {tag}", m, s, rec))
        else:
            raise ValueError(f"{folder} holds neither a simulate run (metrics.json, trajectory.npz) "
                             "nor a tune run (gains.json, summary.json, run.json)")
    names = [r[0] for r in runs]
    twice = [lb for i, lb in enumerate(names) if lb in names[:i]]
    if twice:  # e.g. --labels "a,a before" with a tune folder first (it gives "a before", "a after")
        raise ValueError(f"two runs would both be labelled {twice[0]!r} (a tune folder gives "
                         "'LABEL before' and 'LABEL after'); give --labels that keep them apart")
    return runs


def _same(a, b):
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def differing_settings(runs):
    """Setting names whose values are not the same in every run (a missing one counts)."""
    keys = list(dict.fromkeys(k for _, _, s, _ in runs for k in s))
    diff = []
    for k in keys:
        vals = [s.get(k) for _, _, s, _ in runs]
        if not all(_same(vals[0], v) for v in vals[1:]):
            diff.append(k)
    return diff


def _cell(v):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return "inf" if v == math.inf else f"{v:.4g}"
    return str(v)


def metric_names(runs):
    """Every metric of any run: objective first, then METRIC_NAMES' order, then the rest."""
    from ..sim import METRIC_NAMES
    have = list(dict.fromkeys(k for _, m, _, _ in runs for k in m))
    order = ["objective", *METRIC_NAMES]
    return [k for k in order if k in have] + [k for k in have if k not in order]


def compare_csv(runs) -> str:
    metrics, diff = metric_names(runs), differing_settings(runs)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run", *metrics, *diff])
    for label, m, s, _ in runs:
        w.writerow([label, *(m.get(k, "") for k in metrics), *(s.get(k, "") for k in diff)])
    return buf.getvalue()


def _with_unit(name):
    """'e_rms [m]', 'U_peak [V]'; a name without a unit (or a flag) stays as it is."""
    from ..sweep import UNITS
    unit = UNITS.get(name[:-len("_held_out")] if name.endswith("_held_out") else name)
    return f"{name} [{unit.replace('$^2$', '^2')}]" if unit and unit != "-" else name


def compare_markdown(runs, figure="compare.png", heading="Run comparison (`ukjax compare`)") -> str:
    labels = [r[0] for r in runs]
    metrics, diff = metric_names(runs), differing_settings(runs)
    head = "| metric | " + " | ".join(labels) + " |\n|---|" + "---|" * len(labels)
    lines = [f"# {heading}", "", head]
    lines += ["| " + _with_unit(k) + " | " + " | ".join(_cell(m.get(k)) for _, m, _, _ in runs) + " |"
              for k in metrics]
    lines += ["", "## Settings that differ", ""]
    if diff:
        lines += [head.replace("| metric |", "| setting |")]
        lines += ["| " + k + " | " + " | ".join(_cell(s.get(k)) for _, _, s, _ in runs) + " |" for k in diff]
    else:
        lines += ["None: every run has the same settings."]
    lines += ["", f"![comparison]({figure})", ""]
    return "\n".join(lines)


def _inputs_fingerprint(runs, labels) -> str:
    """Identity of a compare run (its folder's run marker): the input folders (resolved) and the
    labels; the same comparison again may write over its own compare.* files."""
    import hashlib
    key = json.dumps({"runs": [os.path.realpath(r) for r in runs], "labels": labels}, sort_keys=True)
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def _check_out(runs, out) -> None:
    """Refuse an --out that is one of the input folders or inside one (compare would write into
    a run it reads), before anything is created."""
    o = os.path.realpath(out)
    for r in runs:
        r_ = os.path.realpath(r)
        if o == r_:
            raise ValueError(f"--out {out!r} is the input folder {r!r}: compare writes its files into "
                             "a folder of its own; use another --out")
        if os.path.commonpath([o, r_]) == r_:
            raise ValueError(f"--out {out!r} is inside the input folder {r!r}: compare writes its files "
                             "into a folder of its own; use another --out")


def run(runs, out, labels=None, no_progress=False):
    """``ukjax compare DIR DIR ... --out DIR [--labels a,b,...]``.

    Like every command that writes a folder, it holds --out with files.locked_output (the lock,
    a run marker of this comparison's inputs; a folder held by another process, or holding
    another run or files ukjax did not write, is refused) and writes compare.png, compare.csv
    and compare.md into a staging folder that is moved into place once all three are written.
    compare has no --overwrite: a folder holding another run is refused with "use another --out".

    Raises: ValueError / OSError with a one-line message, before anything is written.
    Front folders (`ukjax front`) are compared as fronts: every front on one plot (_run_fronts).
    """
    from . import front_compare as front_app
    if any(os.path.isdir(r) and front_app.is_front_folder(r) for r in runs):
        return _run_fronts(runs, out, labels)
    from . import progress
    say = progress.stages("compare", 2, progress.wanted(no_progress)) or (lambda text: None)
    say(f"reading {len(runs)} run folder(s)")
    loaded = load_runs(runs, labels)
    _check_out(runs, out)
    files.check_writable(out)
    fp = _inputs_fingerprint(runs, [lb for lb, *_ in loaded])
    with contextlib.ExitStack() as stack:
        try:
            folder = stack.enter_context(files.locked_output(out, "compare", fp, other="other runs or labels"))
        except ValueError as err:  # the refusal's advice, without the --overwrite compare lacks
            msg = str(err)
            cut = msg.find("; use another --out")
            if cut < 0 or "--overwrite" not in msg[cut:]:
                raise
            raise ValueError(msg[:cut] + "; use another --out, or an empty one") from None
        with folder.staging() as stage:
            say("drawing compare.png; compare.csv and compare.md")
            write_files(stage, loaded)
            folder.commit(stage)
    print(f"wrote {os.path.join(out, 'compare.md')}")
    return 0


def _run_fronts(runs, out, labels=None):
    """``ukjax compare FRONT_DIR FRONT_DIR ... --out DIR``: the fronts on one plot (compare.png),
    compare.csv and compare.md (app/front.py's compare_fronts), in a locked, staged folder."""
    from . import front_compare as front_app
    bad = [r for r in runs if not (os.path.isdir(r) and front_app.is_front_folder(r))]
    if bad:
        raise ValueError(f"{bad[0]} is not a `ukjax front` folder: compare fronts with fronts only")
    if labels is not None:
        labels = [s.strip() for s in labels.split(",")] if isinstance(labels, str) else list(labels)
        if len(labels) != len(runs) or not all(labels) or len(set(labels)) != len(labels):
            raise ValueError(f"--labels needs {len(runs)} distinct non-empty names, got {len(labels)}")
    else:
        labels = [os.path.basename(os.path.normpath(f)) or f for f in runs]
        labels = [f"{lb}#{i + 1}" if labels.count(lb) > 1 else lb for i, lb in enumerate(labels)]
    for r in runs:
        front_app.load_front(r)  # unreadable fronts: one line, before the folder is touched
    _check_out(runs, out)
    files.check_writable(out)
    fp = _inputs_fingerprint(runs, labels)
    with files.locked_output(out, "compare", fp, other="other runs or labels") as folder:
        with folder.staging() as stage:
            front_app.compare_fronts(runs, labels, stage)
            folder.commit(stage)
    print(f"wrote {os.path.join(out, 'compare.md')}")
    return 0
