"""The UFL forms of heat conduction, term by term.

With :math:`v` the test function, :math:`w` a temperature (trial function or Function) and the
coefficients UFL expressions (constants, functions of the FE space or of a quadrature space):

* :func:`mass` -- :math:`\\int_\\Omega \\rho c\\,w\\,v\\,dx`;
* :func:`conduction` -- :math:`\\int_\\Omega k\\,\\nabla w\\cdot\\nabla v\\,dx`;
* :func:`conduction_derivative` -- :math:`\\int_\\Omega \\partial_T k\\;\\delta T\\,\\nabla w\\cdot\\nabla v\\,dx`,
  the part of the Gateaux derivative of :func:`conduction` that UFL cannot see when :math:`k` is
  sampled from :math:`w` at quadrature points;
* :func:`inward_flux` -- the heat entering through a side, :math:`q = k\\,\\partial_n T`, of each
  condition: ``Neumann`` :math:`q = g`, ``Convection`` :math:`q = -h(w - T_\\infty)`,
  ``Radiation`` :math:`q = -\\varepsilon\\sigma(w^4 - T_\\infty^4)`;
* :func:`boundary_load` -- :math:`\\sum_{\\text{sides}}\\sum_{\\text{conditions}} \\int_{\\Gamma} q(w)\\,v\\,ds`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from comparison.problem import STEFAN_BOLTZMANN, Convection, FluxCondition, Neumann, Radiation

#: The coefficients each flux condition needs, by its field names.
FLUX_FIELDS: dict[type, tuple[str, ...]] = {
    Neumann: ("flux",),
    Convection: ("h", "ambient"),
    Radiation: ("emissivity", "ambient"),
}


def mass(c: Any, w: Any, v: Any, dx: Any) -> Any:
    """:math:`\\int \\rho c\\,w\\,v\\,dx`."""
    return c * w * v * dx


def conduction(k: Any, w: Any, v: Any, dx: Any) -> Any:
    """:math:`\\int k\\,\\nabla w\\cdot\\nabla v\\,dx`."""
    import ufl

    return k * ufl.inner(ufl.grad(w), ufl.grad(v)) * dx


def conduction_derivative(dk: Any, w: Any, dw: Any, v: Any, dx: Any) -> Any:
    """:math:`\\int \\partial_T k(x, w)\\,\\delta w\\,\\nabla w\\cdot\\nabla v\\,dx`."""
    import ufl

    return dk * dw * ufl.inner(ufl.grad(w), ufl.grad(v)) * dx


def inward_flux(condition: FluxCondition, data: Mapping[str, Any], w: Any) -> Any:
    """The UFL expression of the heat entering by ``condition``, :math:`q = k\\,\\partial_n T`, at temperature ``w``.

    ``data`` holds the condition's fields (:data:`FLUX_FIELDS`) as UFL coefficients.
    """
    if isinstance(condition, Neumann):
        return data["flux"]
    if isinstance(condition, Convection):
        return -data["h"] * (w - data["ambient"])
    if isinstance(condition, Radiation):
        return -data["emissivity"] * STEFAN_BOLTZMANN * (w**4 - data["ambient"] ** 4)
    raise TypeError(f"no UFL flux for {type(condition).__name__}")


def boundary_load(terms: Sequence[tuple[int, FluxCondition, Mapping[str, Any]]], w: Any, v: Any, ds: Any) -> Any:
    """:math:`\\sum \\int_{\\Gamma_i} q(w)\\,v\\,ds` over ``terms`` = ``(side tag, condition, data)`` (None if empty)."""
    forms = [inward_flux(cond, data, w) * v * ds(tag) for tag, cond, data in terms]
    return sum(forms[1:], forms[0]) if forms else None
