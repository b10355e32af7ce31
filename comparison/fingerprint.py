"""Fingerprints: a text, the same in every process, that decides what a value computes or holds.

The store keys a run by its problem's fingerprint (with the solver, its parameters and its
code), so a fingerprint must change whenever the problem's data change, and must not change
from one process to the next. :func:`identity` builds it recursively:

* numbers, strings and ``None`` by their (exact, round-tripping) ``repr``; numpy arrays by
  dtype, shape and a hash of their bytes; containers element by element (dicts in their
  order: the order of a problem's boundary sides decides its corners);
* dataclass instances (``Box``, ``Material``, ``Dirichlet``, ...) by their class and fields
  (those that take part in equality: a ``compare=False`` field is a cache),
  other objects by their class and attributes (never by a ``repr`` that may hold a memory
  address);
* functions by their name, source text and compiled code (two lambdas on one source line
  differ in their code), defaults, closure values and the globals their code names: module
  constants and helpers of the function's own package, followed into those helpers, and
  ``module.name`` attributes of such packages (``exact.plate_theta``); library modules by
  their name;
* bound methods with their object, ``functools.partial`` with its arguments.

A value met again inside itself (a recursive closure) is named, not followed.

Beside the problem's fingerprint, a run is keyed by its solver's code
(:func:`code_version`) and parameters: :func:`run_key` puts them together.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import inspect
import sys
import types
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .records import Job

__all__ = ["code_version", "identity", "problem_fingerprint", "run_key"]

#: Bump when the harness changes what it measures, so stored runs are recomputed.
HARNESS_VERSION = "1"
#: Modules whose source is not part of a solver's code version (the framework and the base classes).
_FRAMEWORK = {"comparison", "abc", "builtins"}


def problem_fingerprint(problem: Any) -> str:
    """A 16-hex-digit hash of every field of a :class:`~comparison.Problem` but its ``info``
    (kept per problem object: problems are frozen, and a study asks for each one many times)."""
    known = _FINGERPRINTS.get(id(problem))
    if known is not None and known[0] is problem:
        return known[1]
    items = [f"{f.name}={identity(getattr(problem, f.name))}" for f in dataclasses.fields(problem) if f.name != "info"]
    fp = hashlib.sha256("\x1f".join(items).encode()).hexdigest()[:16]
    if len(_FINGERPRINTS) >= 1024:
        _FINGERPRINTS.clear()
    _FINGERPRINTS[id(problem)] = (problem, fp)
    return fp


#: fingerprints by problem object (the object is kept, so its id is not reused meanwhile)
_FINGERPRINTS: dict[int, tuple[Any, str]] = {}


def identity(value: Any) -> str:
    """The process-independent identity of ``value`` (see the module)."""
    return _identity(value, ())


def _identity(v: Any, seen: tuple[int, ...]) -> str:
    if v is None or isinstance(v, (bool, int, float, complex, str, bytes)):
        return repr(v)
    if isinstance(v, np.generic):
        return f"{type(v).__name__}({v.item()!r})"
    if isinstance(v, np.ndarray):
        data = np.ascontiguousarray(v)
        digest = hashlib.sha256(data.tobytes() if data.dtype != object else repr(data.tolist()).encode()).hexdigest()
        return f"ndarray({data.dtype.str}, {data.shape}, {digest[:16]})"
    if inspect.ismodule(v):
        return f"module {v.__name__}"
    if id(v) in seen:
        return f"<recursive {type(v).__qualname__}>"
    seen = (*seen, id(v))
    if isinstance(v, (list, tuple)):
        return f"{type(v).__name__}[{', '.join(_identity(x, seen) for x in v)}]"
    if isinstance(v, (set, frozenset)):
        return f"{type(v).__name__}{{{', '.join(sorted(_identity(x, seen) for x in v))}}}"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_identity(k, seen)}: {_identity(x, seen)}" for k, x in v.items()) + "}"
    if isinstance(v, functools.partial):
        return f"partial({_identity(v.func, seen)}, {_identity(v.args, seen)}, {_identity(v.keywords, seen)})"
    if inspect.ismethod(v):
        return f"method({_identity(v.__func__, seen)} of {_identity(v.__self__, seen)})"
    if inspect.isfunction(v):
        return _function(v, seen)
    if inspect.isroutine(v) or isinstance(v, np.ufunc) or inspect.isclass(v):
        return f"{getattr(v, '__module__', None) or ''}.{getattr(v, '__qualname__', None) or v.__name__}"
    cls = type(v)
    name = f"{cls.__module__}.{cls.__qualname__}"
    if dataclasses.is_dataclass(v):
        state = {f.name: getattr(v, f.name) for f in dataclasses.fields(v) if f.compare}  # not caches
    else:
        state = dict(getattr(v, "__dict__", {}))
    call = next((vars(k)["__call__"] for k in cls.__mro__ if "__call__" in vars(k)), None)
    code = _identity(call, seen) if inspect.isfunction(call) else ""
    return f"{name}({code}; {', '.join(f'{k}={_identity(x, seen)}' for k, x in sorted(state.items()))})"


def _function(f: types.FunctionType, seen: tuple[int, ...]) -> str:
    try:
        source = inspect.getsource(f)
    except (OSError, TypeError):
        source = ""
    parts = [f"{f.__module__}.{f.__qualname__}", source, _code(f.__code__),
             _identity(f.__defaults__, seen), _identity(f.__kwdefaults__, seen)]
    for cell in f.__closure__ or ():
        try:
            parts.append(_identity(cell.cell_contents, seen))
        except ValueError:  # an empty cell
            parts.append("<empty>")
    own = (f.__module__ or "").split(".")[0]
    names = _names(f.__code__)
    for name in names:
        if name not in f.__globals__:
            continue
        g = f.__globals__[name]
        if inspect.ismodule(g):
            parts.append(f"{name}: module {g.__name__}")
            if g.__name__.split(".")[0] == own:  # helpers of the own package, used as module.name
                parts += [f"{name}.{a}: {_identity(getattr(g, a), seen)}" for a in names if a != name and hasattr(g, a)]
        elif _local(g, own):
            parts.append(f"{name}: {_identity(g, seen)}")
    return "\n".join(parts)


def _local(g: Any, own: str) -> bool:
    """Whether a global is data or a helper of the function's own package (followed), not a
    library's function or class (named only)."""
    module = getattr(g, "__module__", None) if (inspect.isroutine(g) or inspect.isclass(g)) else None
    return module is None or module.split(".")[0] == own


def _code(code: types.CodeType) -> str:
    """Bytecode, constants and names of a code object and of the code objects inside it."""
    return f"code({code.co_code.hex()}; {', '.join(_const(c) for c in code.co_consts)}; {code.co_names})"


def _const(c: Any) -> str:
    if isinstance(c, types.CodeType):
        return _code(c)
    if isinstance(c, frozenset):  # `x in {...}`: its repr's order follows the string hash seed
        return "frozenset{" + ", ".join(sorted(_const(x) for x in c)) + "}"
    if isinstance(c, tuple):
        return "(" + ", ".join(_const(x) for x in c) + ")"
    return repr(c)


def _names(code: types.CodeType) -> list[str]:
    """The global and attribute names a code object (and any inside it) uses, in order."""
    out = list(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            out += [n for n in _names(c) if n not in out]
    return list(dict.fromkeys(out))


# -- the solver's code ---------------------------------------------------------------------------
def _source_modules(cls: type) -> list[str]:
    """The modules of ``cls`` and its base classes (the framework's own excepted), and the
    modules of their distribution's package that they import, transitively (a helper module
    that a solver imports from is part of what it computes)."""
    todo = [k.__module__ for k in cls.__mro__ if k.__module__.split(".")[0] not in _FRAMEWORK]
    seen: list[str] = []
    while todo:
        name = todo.pop()
        module = sys.modules.get(name)
        if name in seen or module is None:
            continue
        seen.append(name)
        top = name.split(".")[0]
        for value in vars(module).values():
            used = value.__name__ if inspect.ismodule(value) else getattr(value, "__module__", None)
            if isinstance(used, str) and used.split(".")[0] == top and used not in seen:
                todo.append(used)
    return seen


@functools.cache
def code_version(cls: type) -> str:
    """A hash of a solver's source: the modules of its class and base classes (the framework's
    own excepted), the modules of their package that they import, and every module of a leaf
    package (one without subpackages) that one of them lives in: a method package is one unit."""
    h = hashlib.sha256(HARNESS_VERSION.encode())
    files: set[Path] = set()
    for name in _source_modules(cls):
        path = getattr(sys.modules.get(name), "__file__", None)
        if not path:
            continue
        p = Path(path)
        in_package = "." in name or p.name == "__init__.py"
        files.update(p.parent.glob("*.py") if in_package and _is_leaf(p.parent) else [p])
    for f in sorted(files):
        h.update(f.read_bytes())
    if not files:
        with contextlib.suppress(OSError, TypeError):
            h.update(inspect.getsource(cls).encode())
    return h.hexdigest()[:16]


def _is_leaf(folder: Path) -> bool:
    return not any((sub / "__init__.py").exists() for sub in folder.iterdir() if sub.is_dir())


def run_key(job: Job, cls: type | None) -> str:
    """The store key of a run: problem fingerprint, solver, resolution, parameters, code version."""
    parts = [problem_fingerprint(job.problem), job.solver, str(job.resolution), job.params_json,
             code_version(cls) if cls is not None else "missing"]
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:20]
