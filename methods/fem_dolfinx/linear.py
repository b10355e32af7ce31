"""PETSc Krylov solvers for fem-dolfinx's linear systems, built from PETSc options.

A backward-Euler (theta) step of the heat equation solves :math:`(M + \\theta h K) T^{n+1} = b`
with a symmetric positive definite matrix (Dirichlet rows and columns replaced by the
identity). Two families of solvers:

* **direct**: ``ksp_type=preonly``, ``pc_type=lu`` (PETSc's own sparse LU with a
  nested-dissection ordering on one process, MUMPS on several), factorised once per step size;
* **iterative**: conjugate gradients (``ksp_type=cg``) preconditioned by algebraic multigrid,
  hypre's BoomerAMG when this PETSc has hypre (Henson & Yang, Appl. Numer. Math. 41 (2002) 155),
  else PETSc's smoothed-aggregation GAMG (Adams et al., 2004); a step costs a few V-cycles,
  linear in the unknowns, where a 3D sparse LU grows like :math:`n^2` (nested dissection).

:func:`default_options` picks by size (direct up to :data:`DIRECT_LIMIT` unknowns per
process, the solve's fill small enough) and :func:`make_ksp` builds the KSP from those
defaults overridden by the user's options (``--set petsc_options="ksp_rtol=1e-10 pc_type=gamg"``,
parsed by :func:`parse_options`), under an options prefix of its own, then removes them from
PETSc's global options database again. Options that PETSc did not use are refused by name.
"""

from __future__ import annotations

import shlex
from collections.abc import Mapping
from typing import Any

from comparison.solver import ParameterError, _is_number

#: Unknowns per process up to which :func:`default_options` factorises (a 2D plate at 321 x 321
#: is 1e5; a 3D cube of 46^3 the same, whose LU fill is already ~50 times the matrix's)
DIRECT_LIMIT: int = 100_000


def has_hypre() -> bool:
    """Whether this PETSc was built with hypre (BoomerAMG)."""
    from petsc4py import PETSc

    return bool(PETSc.Sys.hasExternalPackage("hypre"))


def amg_options(rtol: float = 1e-8) -> dict[str, str]:
    """CG + algebraic multigrid to the relative residual ``rtol``: BoomerAMG (HMIS coarsening
    and extended+i interpolation, hypre's recommendation for 3D) when available, else GAMG."""
    opts = {"ksp_type": "cg", "ksp_rtol": repr(float(rtol)), "ksp_atol": "1e-300", "ksp_max_it": "10000",
            "ksp_initial_guess_nonzero": "true", "ksp_norm_type": "unpreconditioned"}
    if has_hypre():
        opts.update(pc_type="hypre", pc_hypre_type="boomeramg", pc_hypre_boomeramg_coarsen_type="HMIS",
                    pc_hypre_boomeramg_interp_type="ext+i", pc_hypre_boomeramg_strong_threshold="0.5")
    else:
        opts.update(pc_type="gamg", pc_gamg_type="agg", pc_gamg_agg_nsmooths="1", mg_levels_ksp_type="chebyshev",
                    mg_levels_pc_type="jacobi")
    return opts


def direct_options(processes: int = 1, package: str = "auto") -> dict[str, str]:
    """``preonly`` + LU by ``package`` (``"auto"``: PETSc's own with nested dissection on one process, MUMPS on several)."""
    if package == "auto":
        package = "petsc" if processes == 1 else "mumps"
    opts = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": package}
    if package == "petsc":
        opts["pc_factor_mat_ordering_type"] = "nd"
    return opts


def default_options(unknowns: int, processes: int = 1, rtol: float = 1e-8) -> dict[str, str]:
    """LU up to :data:`DIRECT_LIMIT` unknowns per process, else CG + AMG (:func:`amg_options`)."""
    if unknowns < 0 or processes < 1:
        raise ParameterError(f"unknowns={unknowns!r} and processes={processes!r} must be >= 0 and >= 1")
    return direct_options(processes) if unknowns <= DIRECT_LIMIT * processes else amg_options(rtol)


def parse_options(text: str | Mapping[str, Any] | None) -> dict[str, str]:
    """PETSc options from ``"ksp_type=cg pc_type=gamg"``, ``"-ksp_type cg -pc_type gamg"`` or a mapping.

    Raises
    ------
    ParameterError
        For a word that is neither ``name=value`` nor ``-name [value]``.
    """
    if text is None:
        return {}
    if isinstance(text, Mapping):
        return {str(k).lstrip("-"): _value(v) for k, v in text.items()}
    out: dict[str, str] = {}
    words = shlex.split(str(text))
    i = 0
    while i < len(words):
        w = words[i]
        if "=" in w and w.split("=", 1)[0].lstrip("-"):
            k, v = w.split("=", 1)
            out[k.lstrip("-")] = v
            i += 1
        elif w.startswith("-") and len(w) > 1 and not _is_number(w):
            follows = i + 1 < len(words) and (not words[i + 1].startswith("-") or _is_number(words[i + 1]))
            out[w.lstrip("-")] = words[i + 1] if follows else "true"
            i += 2 if follows else 1
        else:
            raise ParameterError(f"petsc_options: {w!r} is neither name=value nor -name [value]")
    return out


def _value(v: Any) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else str(v)


def make_ksp(A: Any, comm: Any, options: Mapping[str, Any] | str | None = None, *, prefix: str = "heatbench_linear_",
             defaults: Mapping[str, str] | None = None) -> Any:
    """A set-up PETSc KSP on ``A``: ``defaults`` (None: :func:`default_options` for ``A``'s size and
    ``comm``) overridden by ``options``, under ``prefix`` (removed from PETSc's options afterwards).

    Raises
    ------
    ParameterError
        For an option that PETSc did not use (misspelt, or of another solver than the one chosen).
    """
    from petsc4py import PETSc

    if defaults is None:
        defaults = default_options(A.getSize()[0], comm.size)
    merged = {**dict(defaults), **parse_options(options)}
    db = PETSc.Options()
    for key, value in merged.items():
        db.setValue(prefix + key, value)
    try:
        ksp = PETSc.KSP().create(comm)
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(A)
        ksp.setFromOptions()
        ksp.setUp()
        unused = [k for k in parse_options(options) if not db.used(prefix + k)]
    finally:
        for key in merged:
            db.delValue(prefix + key)
    if unused:
        raise ParameterError(f"petsc_options: {', '.join(map(repr, unused))} not used by PETSc "
                             f"(ksp {ksp.getType()}, pc {ksp.getPC().getType()}); check the names")
    return ksp
