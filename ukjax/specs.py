"""The sweep specs that ship with ukjax (the repository's sweeps/*.toml, installed as the
package data ukjax.sweeps): spec_file(name) gives a filesystem path to one of them."""
from __future__ import annotations

import importlib.resources
from pathlib import Path


def _folder() -> Path:
    try:  # installed (wheel or editable): the package ukjax.sweeps is the sweeps/ folder
        folder = importlib.resources.files("ukjax.sweeps")
    except ModuleNotFoundError:  # a checkout on sys.path without an install: sweeps/ beside ukjax/
        folder = Path(__file__).resolve().parent.parent / "sweeps"
    return Path(str(folder))


def known_specs() -> tuple:
    """Names of the shipped specs, e.g. ('fig8_9.toml', ...)."""
    folder = _folder()
    return tuple(sorted(p.name for p in folder.glob("*.toml"))) if folder.is_dir() else ()


def spec_file(name: str) -> str:
    """Filesystem path of the shipped spec ``name`` ('fig8_9.toml'; the '.toml' may be left out).

    Raises ValueError naming the known specs when there is no such spec.
    """
    known = known_specs()
    fname = name if name.endswith(".toml") else name + ".toml"
    if "/" in fname or "\\" in fname or fname not in known:
        raise ValueError(f"unknown spec {name!r}; the shipped specs are: {', '.join(known) or 'none'}")
    return str(_folder() / fname)


def _gains_folder() -> Path:
    return Path(str(importlib.resources.files("ukjax.gains")))


def gains_file(name: str) -> str:
    """Filesystem path of a shipped gains file (ukjax/gains/NAME.json; '.json' may be left out)."""
    folder = _gains_folder()
    fname = name if name.endswith(".json") else name + ".json"
    known = sorted(p.name for p in folder.glob("*.json"))
    if "/" in fname or fname not in known:
        raise ValueError(f"unknown gains file {name!r}; shipped: {', '.join(known) or 'none'}")
    return str(folder / fname)


def shipped_or_path(path: str, lookup, folders: tuple) -> str:
    """``path`` as given, or the shipped file it names when it is no file here: a bare name (with
    or without its extension) or FOLDER/NAME for a folder in ``folders`` (the repository's
    sweeps/ and ukjax/gains/, so the README's commands work from any folder after install)."""
    parts = path.replace("\\", "/").split("/")
    name = parts[-1]
    if len(parts) == 1 or "/".join(parts[:-1]).rstrip("/") in folders:
        try:
            return lookup(name)
        except ValueError:
            pass
    return path


def known_gains() -> tuple:
    """Names of the shipped gains files, e.g. ('circle_arc_24V_tc1ms.json', ...)."""
    folder = _gains_folder()
    return tuple(sorted(p.name for p in folder.glob("*.json"))) if folder.is_dir() else ()
