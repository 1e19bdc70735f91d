"""A regular (non-editable) install works away from the source tree (issue 9, item 7).

Builds a wheel of the project (`pip wheel --no-deps`, from a copy of the files a wheel is built
from, so the source tree gets no build/ or egg-info), installs it with `pip install --no-deps
--no-index --target DIR` (no download: the dependencies are the ones this venv already has) and
runs everything with PYTHONPATH=DIR from an empty working directory. Checks that ukjax is imported
from DIR, not from the checkout, that the shipped sweep specs and the bench's peers and worker are
inside the installed package, and that `ukjax reproduce --out r --T 2.5` succeeds (T > t_s = 2 s), Figs. 8-9
included (they need the spec fig8_9.toml).
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: what a wheel is built from (pyproject.toml names the packages; sweeps/ is ukjax.sweeps)
SOURCES = ("pyproject.toml", "README.md", "ukjax", "sweeps", "_ukjax_launch.py")


def _pip_ok() -> bool:
    r = subprocess.run([sys.executable, "-m", "pip", "--version"], capture_output=True, text=True)
    return r.returncode == 0


def _run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} exited {r.returncode}:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(site, env, cwd): the wheel installed in `site`; env runs it from there; cwd is empty."""
    if not _pip_ok():
        pytest.skip("pip is not available in this interpreter (python -m pip), so no wheel can be built")
    base = tmp_path_factory.mktemp("install")
    src, wheels, site, cwd = base / "src", base / "wheels", base / "site", base / "work"
    src.mkdir()
    cwd.mkdir()
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(p, src / name)
    env = dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(src)], env=env)
    (wheel,) = wheels.glob("ukjax-*.whl")
    _run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target", str(site),
          str(wheel)], env=env)
    shutil.rmtree(src)  # nothing of the source copy may be needed from here on
    env.update(PYTHONPATH=str(site), MPLBACKEND="Agg", JAX_PLATFORMS="cpu")
    env.pop("PYTHONHOME", None)
    return site, env, cwd


WHERE = """
import json, os, ukjax, ukjax.specs, ukjax.bench.harness
from ukjax.bench import peers, runner
print(json.dumps({
    "ukjax": ukjax.__file__, "peers": peers.__file__, "runner": runner.__file__,
    "spec": ukjax.specs.spec_file("fig8_9.toml"), "specs": ukjax.specs.known_specs(),
    "bench_run": callable(ukjax.bench.harness.run)}))
"""


def test_wheel_carries_specs_and_bench(installed):
    site, env, cwd = installed
    where = json.loads(_run([sys.executable, "-c", WHERE], env=env, cwd=cwd).stdout.strip().splitlines()[-1])
    for k in ("ukjax", "peers", "runner", "spec"):
        assert Path(where[k]).resolve().is_relative_to(site.resolve()), (k, where[k], "not in the install")
        assert not Path(where[k]).resolve().is_relative_to(ROOT), (k, where[k], "from the source tree")
    assert Path(where["spec"]).is_file() and Path(where["spec"]).name == "fig8_9.toml"
    assert set(where["specs"]) == {p.name for p in (ROOT / "sweeps").glob("*.toml")}
    assert where["bench_run"]
    assert (site / "bin" / "ukjax").is_file(), "the console script ukjax is not installed"


def test_reproduce_from_the_wheel(installed):
    """`ukjax reproduce --out r --T 2.5` from an empty folder, Figs. 8-9 included (T must exceed t_s = 2 s)."""
    site, env, cwd = installed
    r = _run([sys.executable, "-m", "ukjax.cli", "reproduce", "--out", "r", "--T", "2.5"], env=env, cwd=cwd)
    out = cwd / "r"
    for fig in ("fig08.png", "fig09.png"):
        assert (out / fig).is_file(), f"{fig} missing; stderr: {r.stderr[-2000:]}"
    assert len(list(out.glob("*.png"))) >= 9
    assert not (ROOT / "r").exists()
