"""The docs site builds strictly (so CI fails on a broken link or a page missing from the nav),
its command pages list every flag of every parser, a broken link really fails the build, the
README stays a front page, and nothing shipped points outside the repository.

Needs the docs extra (`pip install -e '.[test,docs]'`, the README's test command): without
mkdocs the build tests fail, on purpose, rather than skip, so CI cannot pass without them.
"""
import argparse
import html
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ukjax import cli

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
README_MAX_LINES = 300


def _mkdocs(cwd, site):
    try:
        import mkdocs
        import mkdocstrings
        del mkdocs, mkdocstrings
    except ImportError as err:
        pytest.fail(f"the docs extra is not installed ({err}); run pip install -e '.[test,docs]'")
    # no -q: mkdocs counts the warnings that --strict turns into a failure only at its usual
    # log level, so a quiet strict build passes with broken links
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(site)],
                       cwd=cwd, capture_output=True, text=True, timeout=300)
    r.warnings = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.startswith("WARNING")]
    return r


def _subparsers():
    ap = cli.build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return ap, sub.choices


def _text(page: Path) -> str:
    return html.unescape(re.sub(r"<[^>]+>", "", page.read_text(encoding="utf-8")))


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    site = tmp_path_factory.mktemp("site") / "site"
    r = _mkdocs(ROOT, site)
    assert r.returncode == 0 and not r.warnings, f"mkdocs build --strict failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return site


def test_docs_build_strictly_with_a_page_per_command_listing_every_flag(site):
    ap, subs = _subparsers()
    index = _text(site / "commands" / "index.html")
    for name, parser in subs.items():
        page = site / "commands" / name / "index.html"
        assert page.is_file(), f"no generated page for `ukjax {name}`"
        assert f"ukjax {name}" in index, name
        text = _text(page)
        for a in parser._actions:
            for opt in a.option_strings:
                assert opt in text, f"`ukjax {name}`: {opt} missing from its docs page"
            if not a.option_strings:
                assert (a.metavar or a.dest) in text, (name, a.dest)
        # the defaults come from the parser: one the help appends must be on the page
        for a in parser._actions:
            if a.option_strings and a.default not in (None, False, argparse.SUPPRESS) and "%(default)" not in (a.help or ""):
                assert str(a.default) in text, (name, a.option_strings, a.default)
    assert "--version" in index
    # every page of the nav is built, the API reference rendered from the docstrings
    api = _text(site / "api" / "index.html")
    assert "ukjax.simulate" in api and "Run one rollout under one jit" in api


def test_a_broken_link_fails_the_strict_build(tmp_path):
    for name in ("mkdocs.yml", "docs_hooks.py"):
        shutil.copy2(ROOT / name, tmp_path / name)
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    with open(tmp_path / "docs" / "index.md", "a", encoding="utf-8") as f:
        f.write("\nSee [a page that is not there](no-such-page.md).\n")
    r = _mkdocs(tmp_path, tmp_path / "site")
    assert r.returncode != 0
    assert any("no-such-page.md" in w for w in r.warnings), r.warnings


def test_readme_is_a_front_page_whose_links_resolve():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines (at most {README_MAX_LINES})"
    text = "\n".join(lines)
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    assert links, "the README links into the docs"
    for link in links:
        if "://" in link:
            continue
        assert (ROOT / link).exists(), f"README links to {link}, which is not in the repository"
    for page in sorted((ROOT / "docs").glob("*.md")):
        if page.name == "index.md":
            continue
        assert f"docs/{page.name}" in text, f"README does not link to docs/{page.name}"


def test_ci_runs_the_readme_test_command_verbatim():
    readme = README.read_text(encoding="utf-8")
    (line,) = [ln.strip() for ln in readme.splitlines() if "python -m pytest" in ln and "pip install" in ln]
    assert "'.[test,docs]'" in line
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert line in [ln.strip() for ln in ci.splitlines()], f".ci/run does not run the README's {line!r}"


#: what shipped files must not point at: the workspace outside the repository and notes that are
#: not in it (the reading notes now live in docs/model.md)
OUTSIDE = re.compile(r"\.\./shared|/work/|NOTES\.md|STYLE\.md")


def test_nothing_shipped_points_outside_the_repository():
    files = [README, ROOT / "CITATION.cff", ROOT / "CHANGELOG.md", ROOT / "mkdocs.yml"]
    files += sorted((ROOT / "docs").rglob("*.md")) + sorted((ROOT / "ukjax").rglob("*.py"))
    files += sorted((ROOT / "ukjax").rglob("*.md")) + sorted((ROOT / "sweeps").glob("*.toml"))
    bad = [f"{f.relative_to(ROOT)}:{i}: {ln.strip()}" for f in files
           for i, ln in enumerate(f.read_text(encoding="utf-8").splitlines(), 1) if OUTSIDE.search(ln)]
    assert not bad, "\n".join(bad)


def test_one_version_everywhere():
    import importlib.metadata

    import yaml

    import ukjax
    from ukjax._version import __version__
    assert ukjax.__version__ == __version__
    assert importlib.metadata.version("ukjax") == __version__  # pyproject reads ukjax/_version.py
    assert 'dynamic = ["version"]' in (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert str(cff["version"]) == __version__
    assert cff["preferred-citation"]["journal"] == "IEEE Access"
    assert cff["type"] == "software" and cff["authors"]
    assert (ROOT / "ukjax" / "py.typed").is_file()


def test_benchmarks_results_md_is_generated_whole():
    """benchmarks/RESULTS.md is exactly what the bench writes from benchmarks/results.json (no
    hand-written sections: the history of the rounds is benchmarks/JOURNAL.md)."""
    import json

    from ukjax.bench import harness
    res = json.loads((ROOT / "benchmarks" / "results.json").read_text(encoding="utf-8"))
    want = harness.report_markdown(res, res["machine"]["cores"])
    assert (ROOT / "benchmarks" / "RESULTS.md").read_text(encoding="utf-8") == want
