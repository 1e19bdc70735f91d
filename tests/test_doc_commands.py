"""Every command line of the README and of the docs pages runs, from an empty folder, against a
regular (non-editable) install: the wheel that tests/test_install.py builds.

What counts as a command line: a line of a code block (indented by 4 spaces, or fenced and not
python/toml/json/text) whose command (after `$ `, or after `&&` in an install line) is `ukjax ...`
or `srun ukjax ...`. Inline code in the prose is not a command line. Synopsis lines (with `[`,
`...`, or a placeholder such as DIR, SPEC.toml, FILE.json) are checked for naming a command only.

How the long ones are shortened (the documented mechanism, also on the docs page "Getting
started"): the command line is rewritten before it runs, nothing else changes:
- simulate, tune, bounds: `--T 0.3 --set t_s=0.1` (replacing any --T or t_s given);
- tune: `--steps 2`, `--population 4`, `--robust 2` where given larger;
- front: as simulate, and `--generations 2 --runs 2 --population 4 --points 4`;
- reproduce: `--T 2.5 --no-sweep` (tests/test_install.py runs it with the sweep);
- sweep: the spec (shipped name or file) is replaced by a copy of it with T = 0.3 and
  t_s = 0.1, written beside the page's runs.
Commands that need several processes or hosts (`--distributed`, `srun`, a line ending in `&`,
a scheduler's script line with `$VARIABLES` or a glob, as the job-array page's sbatch script)
and `ukjax bench` (minutes) are parsed only, by the installed ukjax's own parser; so are, in
the normal suite, the lines that take tens of seconds even shortened (``slow``: reproduce, which
tests/test_install.py runs from the wheel, and the robust or CMA-ES tunes): `pytest -m slow`
runs them.

Each page runs in its own empty folder, its lines in order (a `compare` reads the runs of the
lines before it), with one compilation cache shared by all.
"""
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from test_install import _run, installed  # noqa: F401  (the module-scoped wheel fixture)

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
NOT_SHELL = {"python", "py", "toml", "json", "text", "yaml", "cff"}
PLACEHOLDER = re.compile(r"^(?:[A-Z][A-Z0-9_]*(?:[.:][A-Za-z0-9_]+)*|[A-Z]+=[A-Z]+)$")
SHORT_T, SHORT_TS = "0.3", "0.1"


def code_lines(text: str):
    """The lines of the code blocks of a Markdown text (indented blocks and non-python fences)."""
    out, fence, prev_blank = [], None, True
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("```"):
            if fence is None:
                fence = s[3:].strip().lower() or "sh"
            else:
                fence = None
            continue
        if fence is not None:
            if fence not in NOT_SHELL:
                out.append(line)
        elif line.startswith("    ") and (prev_blank or (out and out[-1] is not None)):
            out.append(line)
            prev_blank = False
            continue
        elif s:
            out.append(None)  # a prose line ends an indented block
        prev_blank = not s
    joined = []  # a shell line continued with a trailing backslash is one line
    for ln in out:
        if ln is not None and joined and joined[-1] is not None and joined[-1].rstrip().endswith("\\"):
            joined[-1] = joined[-1].rstrip()[:-1] + " " + ln.strip()
        else:
            joined.append(ln)
    return [ln for ln in joined if ln is not None]


def commands(text: str):
    """(kind, argv) for every ukjax command of a page: kind 'run', 'parse' or 'synopsis'."""
    found = []
    for line in code_lines(text):
        s = line.strip()
        if s.startswith("$ "):
            s = s[2:]
        s = re.sub(r"\s+#.*$", "", s)  # a trailing comment
        background = s.endswith("&")
        for part in s.rstrip("&").split("&&"):
            part = part.strip()
            srun = part.startswith("srun ukjax ")
            if srun:
                part = part[len("srun "):]
            if not part.startswith("ukjax ") and part != "ukjax":
                continue
            if "[" in part or "..." in part:
                found.append(("synopsis", part.split()[1:2]))
                continue
            part = os.path.expandvars(part.replace("$RESUME", ""))
            argv = shlex.split(part)[1:]
            if any(PLACEHOLDER.match(a) for a in argv):
                found.append(("synopsis", argv[:1]))
            elif (srun or background or "--distributed" in argv or argv[:1] == ["bench"]
                  or any("$" in a or "*" in a for a in argv)):  # a scheduler's script (job arrays): parsed
                found.append(("parse", argv))
            else:
                found.append(("run", argv))
    return found


def _set_flag(argv, flag, value, only_if_present=False, at_most=None):
    if flag in argv:
        i = argv.index(flag)
        if at_most is None or float(argv[i + 1]) > at_most:
            argv[i + 1] = value
    elif not only_if_present:
        argv += [flag, value]
    return argv


def _short_spec(name_or_path: str, folder: Path) -> str:
    """A copy of the spec with T = SHORT_T and t_s = SHORT_TS (the installed shipped spec, by name)."""
    from ukjax import specs
    path = Path(name_or_path)
    if not path.is_file():
        path = Path(specs.shipped_or_path(name_or_path, specs.spec_file, ("sweeps",)))
    text = path.read_text(encoding="utf-8")
    text = re.sub(r"(?m)^T\s*=.*$", f"T = {SHORT_T}", text)
    text = re.sub(r"(?m)^t_s\s*=.*$", "", text)
    if re.search(r"(?m)^\[fixed\]", text):
        text = re.sub(r"(?m)^\[fixed\]\s*$", f"[fixed]\nt_s = {SHORT_TS}", text, count=1)
    else:
        text = re.sub(r"(?m)^\[grid\]\s*$", f"[fixed]\nt_s = {SHORT_TS}\n\n[grid]", text, count=1)
    out = folder / f"short_{path.stem}.toml"
    out.write_text(text, encoding="utf-8")
    return str(out)


def shortened(argv, folder: Path):
    """argv rewritten to run in seconds (the module docstring's rules)."""
    argv = list(argv)
    cmd = argv[0] if argv else ""
    if cmd in ("simulate", "tune", "bounds", "front"):
        argv = _set_flag(argv, "--T", SHORT_T)
        sets = [i for i, a in enumerate(argv) if a == "--set" and argv[i + 1].startswith("t_s=")]
        for i in reversed(sets):
            del argv[i:i + 2]
        argv += ["--set", f"t_s={SHORT_TS}"]
    if cmd == "tune":
        argv = _set_flag(argv, "--steps", "2")
        argv = _set_flag(argv, "--population", "4", only_if_present=True)
        argv = _set_flag(argv, "--robust", "2", only_if_present=True, at_most=2)
    if cmd == "front":
        for flag, v in (("--generations", "2"), ("--runs", "2"), ("--population", "4"), ("--points", "4")):
            argv = _set_flag(argv, flag, v)
        argv = _set_flag(argv, "--robust", "2", only_if_present=True, at_most=2)
    if cmd == "reproduce":
        argv = _set_flag(argv, "--T", "2.5")
        argv += [] if "--no-sweep" in argv else ["--no-sweep"]
    if cmd == "sweep":
        argv[1] = _short_spec(argv[1], folder)
    return argv


def test_the_pages_have_command_lines_and_the_parser_knows_every_synopsis():
    from ukjax import cli
    ap = cli.build_parser()
    import argparse
    known = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction)).choices
    total = 0
    for page in PAGES:
        for kind, argv in commands(page.read_text(encoding="utf-8")):
            total += 1
            if argv and not argv[0].startswith("-") and argv[0] not in ("COMMAND",):
                assert argv[0] in known, f"{page.name}: `ukjax {argv[0]}` is not a command"
    assert total >= 20, total
    readme = [k for k, _ in commands((ROOT / "README.md").read_text(encoding="utf-8"))]
    assert readme.count("run") >= 10  # the tour and the two commands


RUNNER = """
import contextlib, io, json, os, sys, time, traceback
import ukjax
from ukjax.cli import build_parser, main
site = sys.argv[1]
assert os.path.realpath(ukjax.__file__).startswith(os.path.realpath(site)), ukjax.__file__
report = []
for job in json.loads(sys.stdin.read()):
    os.chdir(job["cwd"])
    err, out = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            if job["kind"] == "parse":
                build_parser().parse_args(job["argv"])
                code = 0
            else:
                code = main(job["argv"])
    except SystemExit as e:
        code = e.code
    except BaseException:
        code, err = "traceback", io.StringIO(traceback.format_exc())
    report.append({"page": job["page"], "argv": job["argv"], "code": code, "stderr": err.getvalue()[-1500:],
                   "s": time.perf_counter() - t0})
print(json.dumps(report))
"""


def slow(argv) -> bool:
    """Lines that take tens of seconds even shortened: reproduce (tests/test_install.py runs it
    from the wheel in the normal suite) and the robust or CMA-ES tunes. The normal suite parses
    them; the slow suite (pytest -m slow) runs them too."""
    return argv[:1] == ["reproduce"] or (argv[:1] == ["tune"] and ("--robust" in argv or "--method" in argv))


def test_every_command_line_of_the_readme_and_the_docs_runs_from_an_empty_folder(installed, tmp_path):  # noqa: F811
    """One process of the installed ukjax runs every page's lines in order, in the page's own empty
    folder (in one process, so JAX starts once and the compiled programs are shared); the
    console script itself runs `ukjax --version` and `ukjax list` as a user types them. The slow
    lines (``slow``) are parsed only."""
    _run_the_pages(installed, tmp_path, with_slow=False)


@pytest.mark.slow
def test_every_command_line_runs_slow_ones_included(installed, tmp_path):  # noqa: F811
    _run_the_pages(installed, tmp_path, with_slow=True)


def _run_the_pages(installed, tmp_path, with_slow):  # noqa: F811
    import json
    site, env, _ = installed
    env = dict(env, UKJAX_CACHE_DIR=str(tmp_path / "xla-cache"))
    jobs = []
    for page in PAGES:
        cwd = tmp_path / page.stem
        cwd.mkdir()
        for kind, argv in commands(page.read_text(encoding="utf-8")):
            if kind == "synopsis":
                continue
            if kind == "run" and slow(argv) and not with_slow:
                kind = "parse"
            jobs.append({"page": page.name, "kind": kind, "cwd": str(cwd),
                         "argv": shortened(argv, tmp_path) if kind == "run" else argv})
    assert sum(j["kind"] == "run" for j in jobs) >= 15 and any(j["kind"] == "parse" for j in jobs)
    r = subprocess.run([sys.executable, "-c", RUNNER, str(site)], input=json.dumps(jobs), env=env,
                       cwd=tmp_path, capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads(r.stdout.strip().splitlines()[-1])
    for x in sorted(report, key=lambda x: -x["s"])[:8]:  # the slowest lines (pytest -s shows them)
        print(f"{x['s']:6.1f} s  {x['page']}: ukjax {' '.join(x['argv'])}")
    bad = [f"{x['page']}: ukjax {' '.join(x['argv'])} -> {x['code']}\n{x['stderr']}" for x in report if x["code"] != 0]
    assert not bad, "\n".join(bad)
    for job in jobs:
        argv = job["argv"]
        if job["kind"] == "run" and "--out" in argv:
            assert (Path(job["cwd"]) / argv[argv.index("--out") + 1]).is_dir(), (job["page"], argv)
    # the wheel carries the typing marker, the specs and the gains files that the lines name
    assert (site / "ukjax" / "py.typed").is_file()
    assert (site / "ukjax" / "sweeps" / "fig8_9.toml").is_file() and list((site / "ukjax" / "gains").glob("*.json"))
    for argv in (["--version"], ["list"]):
        out = _run([str(site / "bin" / "ukjax"), *argv], env=env, cwd=tmp_path / "README").stdout
        assert ("ukjax " in out) if argv == ["--version"] else ("fig8_9" in out and "circle_arc_24V_tc1ms" in out)
    assert not any(p.name.startswith("runs") or p.name == "results" for p in ROOT.iterdir()), \
        "a command wrote into the checkout"
