"""The numba cache key (``protocol.jit``) hashes every file a compiled kernel depends on.

numba's own cache checks only a kernel's file; ``protocol.jit`` keys the
cache directory by a hash of the files with compiled code and of the files
marked ``CONSTANTS_MARK`` (constants that kernels freeze). Here every
kernel's source is read: each global it loads that is a project function,
class or constant must come from a hashed file, following ``from X import
NAME`` to where NAME is defined and a constant's assignment to the names it
is computed from (exchange_math's condition codes come from
scenarios.conditions). A kernel that starts depending on an unmarked file
(after a move, say) fails this test instead of running stale cached code.
"""

import ast
import importlib
import inspect
from pathlib import Path
from types import ModuleType, SimpleNamespace

from protocol import jit

ROOT = Path(jit.__file__).resolve().parent.parent


def hashed_files(monkeypatch) -> set[Path]:
    """The files the real cache key reads, recorded from its updates (path, then text, per file)."""
    parts: list[bytes] = []
    recorder = SimpleNamespace(update=parts.append, hexdigest=lambda: "0" * 64)
    monkeypatch.setattr(jit, "hashlib", SimpleNamespace(sha256=lambda: recorder))
    jit._source_hash()
    return {(ROOT / p.decode()).resolve() for p in parts[0::2]}


def project_file(path: str | None) -> Path | None:
    p = None if path is None else Path(path).resolve()
    return p if p is not None and any((ROOT / pkg) in p.parents for pkg in jit._PACKAGES) else None


def globals_loaded(node: ast.AST, module: ModuleType, local: set[str] = frozenset()) -> list[tuple[ModuleType, str]]:
    """(module, name) of every module-level name, or imported module's attribute, that `node` loads."""
    found = []
    for n in ast.walk(node):
        if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load) and n.id not in local and hasattr(module, n.id):
            found.append((module, n.id))
        elif isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id not in local \
                and inspect.ismodule(owner := getattr(module, n.value.id, None)) and hasattr(owner, n.attr):
            found.append((owner, n.attr))
    return found


def defining_files(module: ModuleType, name: str, seen: set | None = None) -> set[Path]:
    """The project files that module's global `name` comes from: where it is defined, and what defines it."""
    seen = set() if seen is None else seen
    if (module.__name__, name) in seen or project_file(getattr(module, "__file__", None)) is None:
        return set()
    seen.add((module.__name__, name))
    value = getattr(module, name, None)
    if inspect.ismodule(value):
        return set()  # its attributes are followed where they are used
    inner = inspect.unwrap(getattr(value, "py_func", value))
    if inspect.isfunction(inner) or inspect.isclass(inner):
        return {f} if (f := project_file(inspect.getsourcefile(inner))) else set()
    files = {project_file(module.__file__)}
    for node in ast.parse(Path(module.__file__).read_text()).body:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                if (alias.asname or alias.name) == name:
                    return defining_files(importlib.import_module(node.module), alias.name, seen)
        targets = [node.target] if isinstance(node, (ast.AnnAssign, ast.AugAssign)) else getattr(node, "targets", [])
        if any(name in {n.id for n in ast.walk(t) if isinstance(n, ast.Name)} for t in targets) and node.value:
            for owner, dep in globals_loaded(node.value, module):
                files |= defining_files(owner, dep, seen)
    return files


def kernel_dependencies(path: Path) -> list[tuple[str, str, Path]]:
    """(kernel, name, file) for every project file a global loaded by a compiled kernel of `path` comes from."""
    module = importlib.import_module(".".join(path.relative_to(ROOT).with_suffix("").parts))
    found = []
    for fn in ast.walk(ast.parse(path.read_text())):
        if not (isinstance(fn, ast.FunctionDef) and any("njit" in ast.unparse(d) for d in fn.decorator_list)):
            continue
        local = {a.arg for a in fn.args.args} | {
            n.id for n in ast.walk(fn) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
        for owner, name in globals_loaded(fn, module, local):
            found += [(fn.name, name, f) for f in defining_files(owner, name)]
    return found


def test_every_file_a_kernel_depends_on_is_in_the_cache_key(monkeypatch):
    hashed = hashed_files(monkeypatch)
    kernels = [p for p in hashed if b"@njit" in p.read_bytes() and p.name != "jit.py"]
    assert len(kernels) >= 6  # rules, local, exchange_math, gaps, averaging, experience_kernels
    deps = [d for p in kernels for d in kernel_dependencies(p)]
    outside = sorted({(k, name, str(f.relative_to(ROOT))) for k, name, f in deps if f not in hashed})
    assert outside == []
    # The walk follows constants to the files they are computed from, across packages.
    files = {f for _, _, f in deps}
    assert {ROOT / "scenarios" / "conditions.py", ROOT / "protocol" / "experience_kernels.py",
            ROOT / "module_node" / "gaps.py"} <= files
