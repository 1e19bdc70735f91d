"""mkdocs hook (mkdocs.yml: hooks): one page per `ukjax` command, generated at build time from
the argparse parsers of ukjax.cli, so the docs and `--help` cannot disagree and a command added
to the CLI gets its page (and its nav entry under "Commands") without an edit here.

Pages: commands/index.md (every command with its one-line help, and the top-level flags) and
commands/<command>.md (usage, description, every flag with its metavar, default and help, and
the topic page that explains it when there is one). Nothing is written into docs/: the pages
exist only in the build.
"""
from __future__ import annotations

import argparse

from mkdocs.structure.files import File

#: the hand-written page that explains a command in depth (a command not listed gets none)
TOPIC = {
    "simulate": ("getting-started.md", "Getting started"),
    "reproduce": ("reproduction.md", "Reproducing the paper"),
    "sweep": ("sweeps.md", "Sweeps and heatmaps"),
    "tune": ("tuning.md", "Tuning gains"),
    "bounds": ("theorem.md", "Theorem 1, measured"),
    "bench": ("performance.md", "Performance"),
    "params": ("model.md", "The model and the paper"),
    "compare": ("tuning.md", "Tuning gains"),
    "list": ("getting-started.md", "Getting started"),
}
NAV_TITLE = "Commands"
FOLDER = "commands"


def _parsers():
    """(top-level parser, {command: (one-line help, parser)}) in the CLI's order."""
    from ukjax import cli
    ap = cli.build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help for a in sub._choices_actions}
    return ap, {name: (helps.get(name, ""), p) for name, p in sub.choices.items()}


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _flag_rows(parser) -> list[str]:
    fmt = parser._get_formatter()
    rows = ["| flag | value | help |", "| --- | --- | --- |"]
    for a in parser._actions:
        if a.help == argparse.SUPPRESS:
            continue
        if a.option_strings:
            flag = ", ".join(f"`{o}`" for o in a.option_strings)
        else:
            flag = f"`{a.metavar or a.dest}` (positional)"
        if a.nargs == 0:
            value = ""
        else:
            value = a.metavar if isinstance(a.metavar, str) else (
                "{" + ",".join(map(str, a.choices)) + "}" if a.choices else a.dest.upper())
            value = f"`{value}`"
        if getattr(a, "required", False) and a.option_strings:
            value += " (required)"
        rows.append(f"| {flag} | {_cell(value)} | {_cell(fmt._expand_help(a) if a.help else '')} |")
    return rows


def command_page(name: str, one_line: str, parser) -> str:
    """The Markdown page of one command."""
    usage = parser.format_usage().strip()
    lines = [f"# ukjax {name}", "", _cell(one_line).rstrip(".") + ".", ""]
    if parser.description:
        lines += [parser.description, ""]
    lines += ["```text", usage, "```", "", "## Flags", "", *_flag_rows(parser), ""]
    if parser.epilog:
        lines += [parser.epilog, ""]
    if name in TOPIC:
        page, title = TOPIC[name]
        lines += [f"More: [{title}](../{page}).", ""]
    lines += ["This page is generated from `ukjax " + name + " --help` when the docs are built.", ""]
    return "\n".join(lines)


def index_page(ap, commands) -> str:
    lines = ["# Commands", "", ap.description or "", "", "```text", ap.format_usage().strip(), "```", "",
             "| command | what it does |", "| --- | --- |"]
    for name, (one_line, _) in commands.items():
        lines.append(f"| [`ukjax {name}`]({name}.md) | {_cell(one_line)} |")
    lines += ["", "## Top-level flags", "", *_flag_rows(ap), "", ap.epilog or "", "",
              "These pages are generated from the argparse parsers of `ukjax/cli.py` when the docs are "
              "built, so they list exactly what `--help` shows.", ""]
    return "\n".join(lines)


def on_config(config, **kwargs):
    """Expand the nav entry `Commands: commands/index.md` into the index and one page per command."""
    _, commands = _parsers()
    entries = [f"{FOLDER}/index.md"] + [{f"ukjax {n}": f"{FOLDER}/{n}.md"} for n in commands]
    nav = config.get("nav") or []
    for i, item in enumerate(nav):
        if isinstance(item, dict) and NAV_TITLE in item:
            nav[i] = {NAV_TITLE: entries}
    return config


def on_files(files, config, **kwargs):
    ap, commands = _parsers()
    pages = {"index": index_page(ap, commands)}
    pages.update({n: command_page(n, h, p) for n, (h, p) in commands.items()})
    for name, text in pages.items():
        files.append(File.generated(config, f"{FOLDER}/{name}.md", content=text))
    return files
