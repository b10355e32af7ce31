"""One cache for reference solutions, keyed by the problem's fingerprint.

A reference builder (registered with :func:`comparison.register_reference`) computes a fine
solution of a problem that has no exact one. Builders are expensive (a fine DOLFINx run, a
method-of-lines solve), and a study asks for the same reference in every run of a problem,
so they go through :func:`cached`: kept in memory for the process and, when the builder can
write its result as arrays, as ``.npz`` under :func:`cache_dir` for the next process. The
key is the builder's name, its version, the problem's fingerprint (every field of the
problem, its material included) and the builder's settings.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from .fingerprint import problem_fingerprint

F = TypeVar("F")

_memory: dict[str, Any] = {}


def cache_dir() -> Path:
    """``$HEATBENCH_CACHE`` or ``~/.cache/heatbench``."""
    return Path(os.environ.get("HEATBENCH_CACHE") or Path.home() / ".cache" / "heatbench")


def reference_key(name: str, version: str, problem: Any, settings: Mapping[str, Any]) -> str:
    """20 hex digits from the builder, its version, the problem's fingerprint and ``settings``."""
    text = "|".join([name, version, problem_fingerprint(problem),
                     json.dumps(dict(settings), sort_keys=True, default=repr)])
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def cached(
    name: str,
    version: str,
    problem: Any,
    settings: Mapping[str, Any],
    build: Callable[[], F],
    *,
    to_arrays: Callable[[F], Mapping[str, np.ndarray]] | None = None,
    from_arrays: Callable[[Mapping[str, np.ndarray]], F] | None = None,
    use: bool = True,
    write: bool = True,
) -> F:
    """The reference ``name`` of ``problem``: from memory, from disk, or from ``build()``.

    Parameters
    ----------
    name, version
        The builder and a version to bump when what it computes changes.
    problem, settings
        What the reference depends on: the problem (by fingerprint) and the builder's options.
    build
        Computes the reference.
    to_arrays, from_arrays
        Write the reference as named arrays and read it back; without them it is kept in
        memory only. A file that cannot be read is recomputed, one that cannot be written skipped.
    use
        ``False`` builds afresh and caches nothing (for tests of the builder itself).
    write
        Whether this process writes the disk cache (one MPI rank does).
    """
    if not use:
        return build()
    key = reference_key(name, version, problem, settings)
    if key in _memory:
        return _memory[key]
    stem = re.sub(r"[^\w.=,()-]+", "_", str(getattr(problem, "name", "problem")))
    path = cache_dir() / name / f"{stem}-{key}.npz"
    ref = None
    if from_arrays is not None and path.is_file():
        try:
            with np.load(path) as data:
                ref = from_arrays({k: data[k] for k in data.files})
        except Exception:  # a damaged or outdated file is recomputed
            ref = None
    if ref is None:
        ref = build()
        if to_arrays is not None and write:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
                np.savez_compressed(tmp, **{k: np.asarray(v) for k, v in to_arrays(ref).items()})  # type: ignore[arg-type]
                os.replace(tmp, path)
            except OSError:
                pass
    _memory[key] = ref
    return ref


def clear() -> None:
    """Forget the references kept in memory (the disk cache stays)."""
    _memory.clear()
