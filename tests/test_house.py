"""The house (issue 9): a pure core under a thin shell. Walks the imports of every module of
ukjax/ (top-level and inside functions) and checks the rules by reading the source."""
import ast
import os

import ukjax

ROOT = os.path.dirname(ukjax.__file__)
#: the shell: the command line, the app layer (files, figures, progress, messages), the bench harness
SHELL = ("ukjax.cli", "ukjax.app", "ukjax.bench")


def _modules():
    out = {}
    for dirpath, _, files in os.walk(ROOT):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(dirpath, f)
                rel = os.path.relpath(path, os.path.dirname(ROOT))[:-3].replace(os.sep, ".")
                name = rel[:-len(".__init__")] if rel.endswith(".__init__") else rel
                out[name] = ast.parse(open(path, encoding="utf-8").read(), path)
    return out


MODULES = _modules()


def _is_package(name):
    return os.path.exists(os.path.join(os.path.dirname(ROOT), *name.split("."), "__init__.py"))


def _main_guard(node):
    t = node.test if isinstance(node, ast.If) else None
    return (isinstance(t, ast.Compare) and isinstance(t.left, ast.Name) and t.left.id == "__name__")


def _walk(tree):
    """Every node, except those under ``if __name__ == "__main__":`` (a script's own entry)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if _main_guard(node):
            continue
        yield node
        stack.extend(ast.iter_child_nodes(node))


def _imports(name, tree):
    """(top-level package names, ukjax module names) imported anywhere in the module."""
    ext, own = set(), set()
    pkg = name if _is_package(name) else name.rsplit(".", 1)[0]
    for node in _walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                (own if a.name.startswith("ukjax") else ext).add(a.name if a.name.startswith("ukjax") else a.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            if not mod.startswith("ukjax"):
                ext.add(mod.split(".")[0])
                continue
            for a in node.names:
                full = f"{mod}.{a.name}"
                own.add(full if full in MODULES else mod)
    return ext, own


def _calls(tree, names):
    return {n.func.id for n in _walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in names}


def _is_shell(name):
    return any(name == s or name.startswith(s + ".") for s in SHELL)


def test_no_import_cycles():
    graph = {m: {o for o in _imports(m, t)[1] if o in MODULES and o != m} for m, t in MODULES.items()}
    # the package __init__ re-exports the public API; its submodules importing "ukjax" itself for
    # __version__ is not a dependency on the API modules
    graph = {m: {o for o in deps if o != "ukjax"} for m, deps in graph.items()}
    state, path = {}, []

    def visit(m):
        state[m] = 1
        path.append(m)
        for o in sorted(graph[m]):
            if state.get(o) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(o):] + [o]))
            if o not in state:
                visit(o)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_argparse_only_in_cli():
    users = {m for m, t in MODULES.items() if "argparse" in _imports(m, t)[0]}
    assert users == {"ukjax.cli"}, users


def test_matplotlib_only_in_the_plotting_module():
    users = {m for m, t in MODULES.items() if "matplotlib" in _imports(m, t)[0]}
    assert users == {"ukjax.app.plots"}, users


def test_core_has_no_files_printing_progress_or_shell():
    bad = {}
    for m, t in MODULES.items():
        if _is_shell(m):
            continue
        ext, own = _imports(m, t)
        found = (ext & {"tqdm", "argparse", "matplotlib", "shutil", "tempfile", "subprocess"})
        found |= {o for o in own if _is_shell(o)}
        found |= _calls(t, {"print", "open", "input", "exit"})
        found |= {f"{n.value.id}.{n.attr}" for n in _walk(t) if isinstance(n, ast.Attribute)
                  and isinstance(n.value, ast.Name) and (n.value.id, n.attr) in
                  {("sys", "exit"), ("sys", "stderr"), ("sys", "stdout"), ("os", "replace"),
                   ("os", "makedirs"), ("os", "remove"), ("np", "save"), ("np", "savez")}}
        if found:
            bad[m] = sorted(found)
    assert not bad, bad


def test_the_walker_sees_what_it_should():
    """The rules above can fail: the walker finds known imports and calls."""
    ext, own = _imports("ukjax.cli", MODULES["ukjax.cli"])
    assert "argparse" in ext
    assert "print" in _calls(MODULES["ukjax.app.messages"], {"print"})
    assert "ukjax.params" in _imports("ukjax.sim", MODULES["ukjax.sim"])[1]
    assert "ukjax.app.files" in _imports("ukjax.app.report", MODULES["ukjax.app.report"])[1]


#: the one environment write the core makes: xla.apply's XLA_FLAGS, before JAX starts (documented)
ENV_WRITERS = {"ukjax.xla"}


def _env_writes(tree) -> bool:
    """Whether the module assigns into an environment mapping (os.environ[...] = / environ[...] =),
    updates or deletes one, or calls os.putenv / os.unsetenv."""
    for n in _walk(tree):
        if isinstance(n, (ast.Assign, ast.AugAssign, ast.Delete)):
            targets = n.targets if isinstance(n, (ast.Assign, ast.Delete)) else [n.target]
            for t in targets:
                if isinstance(t, ast.Subscript) and "environ" in ast.unparse(t.value):
                    return True
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute):
            owner = ast.unparse(n.func.value)
            if "environ" in owner and n.func.attr in ("update", "setdefault", "pop", "clear", "__setitem__"):
                return True
            if owner == "os" and n.func.attr in ("putenv", "unsetenv"):
                return True
    return False


def test_the_core_does_no_io_threads_or_environment_writes():
    """Issue 30: no file I/O (open, Path reads and writes), pickle, ctypes, threads or processes
    in the core, and no environment write but xla.apply's XLA_FLAGS."""
    bad = {}
    for m, t in MODULES.items():
        if _is_shell(m):
            continue
        ext, _ = _imports(m, t)
        found = ext & {"pickle", "ctypes", "threading", "concurrent", "multiprocessing", "subprocess", "shelve",
                       "marshal", "socket"}
        found |= _calls(t, {"open", "exec", "eval"})
        found |= {f".{n.attr}" for n in _walk(t) if isinstance(n, ast.Attribute)
                  and n.attr in ("read_bytes", "read_text", "write_bytes", "write_text", "open")
                  and not (isinstance(n.value, ast.Name) and n.value.id in ("jnp", "np", "jax"))}
        if _env_writes(t) and m not in ENV_WRITERS:
            found.add("environment write")
        if found:
            bad[m] = sorted(found)
    assert not bad, bad
    # and the checks can fail: xla.apply writes XLA_FLAGS, the shell reads files
    assert _env_writes(MODULES["ukjax.xla"])
    assert "open" in _calls(MODULES["ukjax.app.files"], {"open"})


def test_only_the_omni_system_imports_the_omni_robot():
    """The system interface (issue 31): the loop, controllers, metrics and everything else below
    the shell read the System passed to them, not the omni robot's module."""
    users = {m for m, t in MODULES.items() if not _is_shell(m) and "ukjax.robot" in _imports(m, t)[1]}
    assert users == {"ukjax.systems.omni"}, users
