"""Code identity by content: a stage's code version is a hash of the source it runs.

The source a stage runs is its own module and, transitively, every module of the repository's
packages (`PACKAGES`) that it imports. Imports are found by parsing (``ast``), never by importing,
so computing an identity loads no heavy library and a cached rerun stays fast. What counts as an
import: ``import a.b`` and ``from a import b`` anywhere in a module (inside functions and
``TYPE_CHECKING`` blocks too), relative imports, ``b`` when it is a submodule of ``a``, the packages
above every module (Python runs their ``__init__``), and a string constant that is exactly the name
of such a module (the target of an ``importlib.import_module``).

Each module is hashed in a normalised form: the dump of its syntax tree without docstrings and other
bare string statements, without line numbers. A change of comments, docstrings or layout keeps the
version; any change of code changes it. The dump is that of the running Python's ``ast``, so another
Python minor version may give other versions. Third-party code is not part of the identity (the
manifest records the installed package versions). A file's analysis is kept in ``__pycache__`` beside
it, keyed by the sha256 of its bytes, so a process parses only the files changed since another did.
"""

from __future__ import annotations

import ast
import contextlib
import functools
import hashlib
import importlib.util
import json
import os
import re
import sys
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

PACKAGES = ("stages", "schemas")
"""The repository's top-level packages whose modules make up a stage's code identity."""
VERSION_CHARS = 16
"""Hex digits of a code version (those of an artifact version)."""
MODULE_DIGEST_CHARS = 12
"""Hex digits of a module's digest as a manifest records it."""
_MODULE_NAME = re.compile(rf"(?:{'|'.join(PACKAGES)})(?:\.[A-Za-z_][A-Za-z0-9_]*)*")
_BLOCKS = ("body", "orelse", "finalbody")


@dataclass(frozen=True)
class CodeIdentity:
    """The code a stage runs, by content."""

    version: str
    """The stage's code version: sha256 prefix (`VERSION_CHARS` hex) over the whole digests of `modules`."""
    modules: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))
    """{source file relative to the packages' parent folder, e.g. ``stages/track/stage.py``: sha256
    prefix (`MODULE_DIGEST_CHARS` hex) of its normalised source}, every module of the closure; empty for
    a fixed label (``CodeIdentity("toy")``: code outside the packages, such as a test fixture)."""


@dataclass(frozen=True)
class _Analysis:
    """What parsing one source file gives: the sha256 (hex) of its normalised form, and the dotted names
    it may import (absolute, sorted; `_imported_names`)."""

    digest: str
    names: tuple[str, ...]


@dataclass(frozen=True)
class _Module:
    """One module of the closure: the sha256 (hex) of its normalised source, and the existing modules of
    `PACKAGES` it imports."""

    digest: str
    imports: frozenset[str]


@functools.cache
def code_identity(module: str) -> CodeIdentity:
    """The code identity of the dotted ``module`` (a stage passes its ``__name__``); ValueError when it
    is no module of `PACKAGES` on disk. Computed once per process."""
    if _file_of(module) is None:
        raise ValueError(f"{module!r} is not a module of the packages {', '.join(PACKAGES)} on disk")
    digests = dict(sorted((_relative_path(name), _parsed(name).digest) for name in _closure(module)))
    blob = json.dumps(digests, separators=(",", ":")).encode()
    short = {path: digest[:MODULE_DIGEST_CHARS] for path, digest in digests.items()}
    return CodeIdentity(hashlib.sha256(blob).hexdigest()[:VERSION_CHARS], MappingProxyType(short))


def code_version(module: str) -> str:
    """The code version of the dotted ``module``: ``code_identity(module).version``."""
    return code_identity(module).version


def _closure(module: str) -> set[str]:
    """``module``, the packages above it and every module of `PACKAGES` they import, transitively."""
    found: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        for candidate in _with_parents(name):
            if candidate not in found and _file_of(candidate) is not None:
                found.add(candidate)
                todo.extend(_parsed(candidate).imports)
    return found


@functools.cache
def _parsed(module: str) -> _Module:
    """The existing ``module``: its normalised digest and the existing modules it imports.

    The analysis of a file's bytes is kept in ``__pycache__`` beside it (`_cache_file`), as Python keeps
    bytecode there, so a process parses only the files changed since an earlier one did.
    """
    path = _file_of(module)
    assert path is not None, module
    source = path.read_bytes()
    key = hashlib.sha256(source).hexdigest()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    analysis = _read_cached(path, key) or _write_cached(path, key, _analyse(source, path, package))
    imports = frozenset(name for name in analysis.names if _file_of(name) is not None)
    return _Module(analysis.digest, imports)


def _analyse(source: bytes, path: Path, package: str) -> _Analysis:
    """Parse ``source`` (the file ``path`` of ``package``): its normalised digest and imported names."""
    tree = ast.parse(source, filename=str(path))
    names = tuple(sorted(_imported_names(tree, package)))
    return _Analysis(hashlib.sha256(_normalised(tree).encode()).hexdigest(), names)


def _cache_file(path: Path) -> Path:
    """Where the analysis of the source file ``path`` is kept: beside it in
    ``__pycache__/<stem>.<python tag>.spf2-code.json`` (the tag, e.g. ``cpython-311``, because the
    normalised form is that of the running Python)."""
    return path.parent / "__pycache__" / f"{path.stem}.{sys.implementation.cache_tag}.spf2-code.json"


def _read_cached(path: Path, key: str) -> _Analysis | None:
    """The kept analysis of ``path`` when it is that of the bytes of sha256 ``key``; else None."""
    try:
        record = json.loads(_cache_file(path).read_bytes())
        if record["source_sha256"] == key:
            return _Analysis(str(record["digest"]), tuple(str(name) for name in record["imports"]))
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return None


def _write_cached(path: Path, key: str, analysis: _Analysis) -> _Analysis:
    """Keep ``analysis`` of ``path`` (bytes of sha256 ``key``) for later processes, written whole by a rename;
    a folder that cannot be written is skipped. Returns ``analysis``."""
    target = _cache_file(path)
    record = {"source_sha256": key, "digest": analysis.digest, "imports": list(analysis.names)}
    blob = json.dumps(record).encode()
    partial = target.with_name(f"{target.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        target.parent.mkdir(exist_ok=True)
        partial.write_bytes(blob)
        os.replace(partial, target)
    except OSError:
        with contextlib.suppress(OSError):
            partial.unlink(missing_ok=True)
    return analysis


def _imported_names(tree: ast.Module, package: str) -> set[str]:
    """Dotted names that ``tree`` (a module of ``package``) may import: modules, and ``module.name``
    for each name taken from one (a submodule or not; `_parsed` keeps those that are files)."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(node.module, node.level, package)
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
        elif _names_a_module(node):
            names.add(node.value)
    return names


def _names_a_module(node: ast.AST) -> bool:
    """True for a string constant that is exactly a dotted name in `PACKAGES`, e.g. the
    ``"stages.detect.clustering"`` that a stage hands to ``importlib.import_module``."""
    return (isinstance(node, ast.Constant) and isinstance(node.value, str)
            and _MODULE_NAME.fullmatch(node.value) is not None)


def _absolute(module: str | None, level: int, package: str) -> str:
    """The absolute name of ``from <level dots><module> import ...`` written in ``package``."""
    if level == 0:
        return module or ""
    base = package.rsplit(".", level - 1)[0] if level > 1 else package
    return f"{base}.{module}" if module else base


def _normalised(tree: ast.Module) -> str:
    """The dump of ``tree`` without bare string statements (docstrings) and without positions.

    Changes ``tree`` in place (it is parsed for this only)."""
    for node in ast.walk(tree):
        for name in _BLOCKS:
            block = getattr(node, name, None)
            if isinstance(block, list):
                block[:] = [stmt for stmt in block if not _is_bare_string(stmt)]
    return ast.dump(tree)


def _is_bare_string(stmt: ast.AST) -> bool:
    """True for a statement that is only a string constant (a docstring, or an attribute's docstring)."""
    return (isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant)
            and isinstance(stmt.value.value, str))


def _with_parents(module: str) -> list[str]:
    """``a``, ``a.b``, ``a.b.c`` for ``a.b.c``: the packages Python runs before the module."""
    parts = module.split(".")
    return [".".join(parts[: i + 1]) for i in range(len(parts))]


@functools.cache
def _package_dir(package: str) -> Path | None:
    """The folder of the top-level ``package`` found on the import path (nothing is imported)."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations))).resolve()


@functools.cache
def _file_of(module: str) -> Path | None:
    """The source file of the dotted ``module`` of `PACKAGES`; None when it is none (or not one of them)."""
    top, *rest = module.split(".")
    root = _package_dir(top) if top in PACKAGES else None
    if root is None or not all(part.isidentifier() for part in rest):
        return None
    folder = root.joinpath(*rest)
    for path in (folder / "__init__.py", folder.with_suffix(".py") if rest else None):
        if path is not None and path.is_file():
            return path
    return None


def _relative_path(module: str) -> str:
    """The source file of the existing ``module`` relative to its top-level package's parent folder,
    e.g. ``stages/core/store.py``."""
    root, path = _package_dir(module.split(".")[0]), _file_of(module)
    assert root is not None and path is not None, module
    return path.relative_to(root.parent).as_posix()
