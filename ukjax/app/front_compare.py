"""``ukjax compare`` of `ukjax front` folders (issue 32): every front on one plot (compare.png),
compare.csv (run, point, objectives) and compare.md (hypervolume against one shared reference,
the knees)."""
from __future__ import annotations

import csv
import io
import json
import os

import numpy as np

from .. import front as core
from . import files, messages

CMD = "front"
#: the files of a front folder (ukjax compare tells one by these)
FRONT_FILES = ("front.csv", "summary.json", "run.json")


def _with_unit(name: str) -> str:
    """'e_ss_rms [m]' (the units of sweep.UNITS); a name without one stays as it is."""
    from ..sweep import UNITS
    unit = UNITS.get(name)
    return f"{name} [{unit.replace('$^2$', '^2')}]" if unit and unit != "-" else name


def is_front_folder(folder: str) -> bool:
    """Whether a folder holds a `ukjax front` run (front.csv, summary.json, run.json of command front)."""
    if not all(os.path.isfile(os.path.join(folder, f)) for f in FRONT_FILES):
        return False
    try:
        with open(os.path.join(folder, "run.json"), encoding="utf-8") as f:
            return json.load(f).get("command") == CMD
    except (OSError, ValueError, AttributeError):
        return False


def load_front(folder: str) -> dict:
    """A front folder's objectives, points' values (nominal) and ids, knee, run settings."""
    try:
        with open(os.path.join(folder, "summary.json"), encoding="utf-8") as f:
            s = json.load(f)
        with open(os.path.join(folder, "run.json"), encoding="utf-8") as f:
            r = json.load(f)
        with open(os.path.join(folder, "front.csv"), encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        objs = list(s["objectives"])
        vals = np.asarray([[float(row[o]) for o in objs] for row in rows], float).reshape(-1, len(objs))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"cannot read the front in {folder}: {messages.one_line(err)}") from None
    return {"objectives": objs, "values": vals, "ids": [row["point"] for row in rows], "knee": s.get("knee"),
            "summary": s, "run": r}


def compare_fronts(folders, labels, out) -> None:
    """compare.png (every front on one plot), compare.csv (label, point, objectives) and
    compare.md (hypervolume against one shared reference, knees) of front folders, into out."""
    from . import plots
    fronts = [load_front(f) for f in folders]
    objs = fronts[0]["objectives"]
    for f, fr in zip(folders, fronts):
        if fr["objectives"] != objs:
            raise ValueError(f"{f} is a front of {','.join(fr['objectives'])}, {folders[0]} of {','.join(objs)}: "
                             "compare draws fronts of the same objectives")
    allv = np.concatenate([fr["values"] for fr in fronts if len(fr["values"])] or [np.zeros((0, len(objs)))])
    ref = core.REF_MARGIN * allv.max(axis=0) if len(allv) else np.full(len(objs), np.nan)
    fig = plots.front_figure([(lb, fr["values"], fr["ids"], fr["knee"]) for lb, fr in zip(labels, fronts)],
                             [_with_unit(o) for o in objs],
                             title="ukjax compare: " + ", ".join(labels))
    files.save_figure(fig, os.path.join(out, "compare.png"))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run", "point", *objs])
    for lb, fr in zip(labels, fronts):
        for pid, v in zip(fr["ids"], fr["values"]):
            w.writerow([lb, pid, *(repr(float(x)) for x in v)])
    files.write_text(os.path.join(out, "compare.csv"), buf.getvalue())
    lines = ["# Front comparison (`ukjax compare`)", "",
             f"Hypervolume against one reference for all: {core.REF_MARGIN:g} x the largest value of each objective "
             "over every front's points (" + ", ".join(f"{o} {v:.4g}" for o, v in zip(objs, ref)) + ").", "",
             "| run | controller | points | hypervolume (shared reference) | knee | " + " | ".join(f"knee {o}" for o in objs)
             + " |", "|---|---|---|---|---|" + "---|" * len(objs)]
    for lb, fr in zip(labels, fronts):
        hv = core.hypervolume(fr["values"], ref) if len(fr["values"]) else 0.0
        k = fr["ids"].index(fr["knee"]) if fr["knee"] in fr["ids"] else None
        kv = [f"{fr['values'][k][i]:.4g}" if k is not None else "-" for i in range(len(objs))]
        lines.append(f"| {lb} | {fr['run'].get('controller', '-')} | {len(fr['values'])} | {hv:.4g} | "
                     f"{fr['knee'] or '-'} | " + " | ".join(kv) + " |")
    lines += ["", "![fronts](compare.png)", ""]
    files.write_text(os.path.join(out, "compare.md"), "\n".join(lines))

