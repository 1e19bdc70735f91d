"""Compare two output trees of equivalence.sh number by number: every float in every JSON file
and every array in every .npz (results, trajectories); prints the worst relative difference per
file and the overall worst, and exits 1 above the issue's bounds (1e-12; tune's J 1e-9)."""
import json
import math
import pathlib
import sys

import numpy as np


def floats(obj, path=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from floats(v, f"{path}/{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from floats(v, f"{path}[{i}]")
    elif isinstance(obj, float):
        yield path, obj


#: timings and what depends on them (meta.json's first_chunk_s, dt_check_s, rollout_steps_per_s_*)
SKIP = ("seconds", "time_s", "wall", "rate", "versions", "created", "fingerprint", "_s/", "per_s")


def rel(a, b):
    if a == b or (math.isnan(a) and math.isnan(b)):
        return 0.0
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


def main(a_dir, b_dir):
    a_dir, b_dir = pathlib.Path(a_dir), pathlib.Path(b_dir)
    worst_all, bad = 0.0, []
    for fa in sorted(a_dir.rglob("*")):
        fb = b_dir / fa.relative_to(a_dir)
        if fa.suffix not in (".json", ".npz") or "chunks" in fa.parts:
            continue
        if not fb.exists():
            print(f"missing in new: {fa.relative_to(a_dir)}")
            continue
        worst, where = 0.0, ""
        if fa.suffix == ".json":
            A, B = dict(floats(json.loads(fa.read_text()))), dict(floats(json.loads(fb.read_text())))
            for k, v in A.items():
                if any(s in k + "/" for s in SKIP) or k not in B:
                    continue
                r = rel(v, B[k])
                if r > worst:
                    worst, where = r, k
        else:
            A, B = np.load(fa), np.load(fb)
            for k in A.files:
                if k not in B.files or A[k].dtype.kind not in "fc":
                    continue
                x, y = A[k].astype(float).ravel(), B[k].astype(float).ravel()
                if x.shape != y.shape:
                    print(f"{fa.relative_to(a_dir)}:{k}: shapes differ")
                    continue
                d = np.abs(x - y) / np.maximum(np.maximum(np.abs(x), np.abs(y)), 1e-300)
                d[(x == y) | (np.isnan(x) & np.isnan(y))] = 0.0
                if d.size and d.max() > worst:
                    worst, where = float(d.max()), k
        tol = 1e-9 if "tune" in str(fa) else 1e-12
        print(f"{str(fa.relative_to(a_dir)):55s} worst rel {worst:.3g} {where}")
        worst_all = max(worst_all, worst)
        if worst > tol:
            bad.append(str(fa.relative_to(a_dir)))
    print(f"overall worst relative difference: {worst_all:.3g}; above the bound: {bad or 'none'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
