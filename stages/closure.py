"""Import closure of a workflow script within the ``stages`` package.

The workflow declares, as each rule's ``code`` input, every stage source file that the rule's
script can import, so that editing a module reruns exactly the jobs whose code holds it. The
closure is found statically, without importing anything: every ``import`` statement of a
file counts, function-level imports included, so it over-approximates what one run imports. Package ``__init__`` files that declare lazy public names
(:mod:`stages.lazy`, an ``_EXPORTS`` mapping) resolve ``from package import name`` to the
submodule that defines ``name``.

:mod:`modulefinder` would import nothing either, but follows every third-party package too
(NumPy, SciPy, OpenCV, bpy): seconds per script at every DAG parse. This walk reads only the
repository's own files, with a line-oriented scan (an AST walk of every file took a second
per DAG parse).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import os
import re

PACKAGE = "stages"


def _module_file(root: str, module: str) -> str | None:
    """Source file of a ``stages`` module (``stages.x.y``), or None if there is none."""
    parts = module.split(".")
    base = os.path.join(root, *parts)
    if os.path.isfile(os.path.join(base, "__init__.py")):
        return os.path.join(base, "__init__.py")
    if os.path.isfile(base + ".py"):
        return base + ".py"
    return None


def _package_of(module: str, path: str) -> str:
    """The package a module's relative imports start from."""
    return module if path.endswith("__init__.py") else module.rpartition(".")[0]


_FROM = re.compile(r"^[ \t]*from[ \t]+([.\w]+)[ \t]+import[ \t]+(\([^)]*\)|[^\n]*)", re.M)
_IMPORT = re.compile(r"^[ \t]*import[ \t]+([^\n]+)", re.M)
_EXPORTS = re.compile(r"^_EXPORTS[ \t]*=[ \t]*(\{[^}]*\})", re.M)


@functools.cache
def _text(path: str) -> str:
    with open(path, encoding="utf-8") as fh:
        return fh.read()


@functools.cache
def _lazy_exports(path: str) -> dict[str, str]:
    """The ``_EXPORTS`` mapping of a package ``__init__`` (name -> relative submodule)."""
    m = _EXPORTS.search(_text(path))
    if not m:
        return {}
    try:
        value = ast.literal_eval(m.group(1))
    except (ValueError, SyntaxError):
        return {}
    return value if isinstance(value, dict) else {}


def _names(clause: str) -> list[str]:
    """Imported names of an ``import`` clause (``a as b, c`` or a parenthesised list)."""
    clause = re.sub(r"#[^\n]*", "", clause).strip().strip("()")
    return [n.split()[0] for n in clause.replace("\n", " ").split(",") if n.strip()]


def _resolve(base: str, level: int, package: str) -> str:
    """Absolute module name of ``from <level dots><base> import ...`` inside ``package``."""
    if level == 0:
        return base
    parts = package.split(".")
    parts = parts[: len(parts) - (level - 1)]
    return ".".join([*parts, base] if base else parts)


@functools.cache
def _imports(root: str, module: str, path: str) -> frozenset[str]:
    """``stages`` modules one file imports (package ``__init__`` files included)."""
    package = _package_of(module, path)
    text = _text(path)
    found = set()
    for clause in _IMPORT.findall(text):
        found.update(n for n in _names(clause) if n.split(".")[0] == PACKAGE)
    for base, clause in _FROM.findall(text):
        level = len(base) - len(base.lstrip("."))
        target = _resolve(base.lstrip("."), level, package)
        if target.split(".")[0] != PACKAGE:
            continue
        found.add(target)
        target_file = _module_file(root, target)
        lazy = _lazy_exports(target_file) if target_file else {}
        for name in _names(clause):
            sub = f"{target}.{name}"
            if _module_file(root, sub):
                found.add(sub)  # ``from stages import tension``
            elif name in lazy:
                found.add(_resolve(lazy[name].lstrip("."), 1, target))
    out = set()
    for name in found:  # importing a.b.c runs a/__init__ and a/b/__init__ first
        parts = name.split(".")
        out.update(".".join(parts[: i + 1]) for i in range(len(parts)))
    return frozenset(out)


def import_closure(script: str, root: str) -> list[str]:
    """Every ``stages`` source file that ``script`` can import, directly or not.

    Parameters
    ----------
    script : str
        A Python file (a workflow script or a stage module).
    root : str
        The folder holding the ``stages`` package.

    Returns
    -------
    list of str
        Absolute paths, sorted.
    """
    root = os.path.abspath(root)
    seen: dict[str, str] = {}
    todo = sorted(_imports(root, "__main__", os.path.abspath(script)))
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        path = _module_file(root, module)
        if path is None:  # a name imported from a module, not a module
            continue
        seen[module] = path
        todo.extend(sorted(_imports(root, module, path) - set(seen)))
    return sorted(set(seen.values()))


def closure_digest(paths, root) -> str:
    """The sha256 over the files ``paths``: each one's name relative to ``root`` and content.

    The code parameter of a rule (``code_hash`` in ``workflow/rules/common.smk``): it changes
    exactly when the code its script runs changes, wherever the work directory lies.
    """
    digest = hashlib.sha256()
    for path in paths:
        name = os.path.relpath(os.fspath(path), os.fspath(root))
        digest.update(name.encode() + b"\0")
        with open(path, "rb") as fh:
            digest.update(hashlib.sha256(fh.read()).digest())
    return digest.hexdigest()
