"""Shortened copies of the shipped sweep specs for equivalence.sh: T = 1 s, t_s = 0.5 s, and
grid4d's first axis cut to two values (its other axes whole)."""
import pathlib
import sys
import tomllib


def dump(d, prefix=""):
    lines = []
    for table, body in d.items():
        if table == "heatmap":
            for h in body:
                lines.append("[[heatmap]]")
                lines += [f"{k} = {value(v)}" for k, v in h.items()]
            continue
        lines.append(f"[{table}]")
        lines += [f"{k} = {value(v)}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


def value(v):
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list):
        return "[" + ", ".join(value(x) for x in v) + "]"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v)


src, dst = map(pathlib.Path, sys.argv[1:3])
for f in sorted(src.glob("*.toml")):
    if f.stem == "carts":
        continue
    d = tomllib.loads(f.read_text())
    d["sweep"]["T"] = 1.0
    d.setdefault("fixed", {})["t_s"] = 0.5
    d["grid"].pop("t_s", None)
    if f.stem == "grid4d":  # its first axis cut to 2 values, one of them the paper's (a heatmap's `at`)
        k, v = next(iter(d["grid"].items()))
        d["grid"][k] = [v["start"], 2.0] if isinstance(v, dict) else v[:2]
        d["heatmap"] = [h for h in d.get("heatmap", []) if k not in (h.get("x"), h.get("y"))]
    (dst / f.name).write_text(dump(d))
