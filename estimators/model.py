r"""Model descriptions of the seed's class (8).

A plant is *described*, not hand-coded: the equation

.. math::

    \sum_{\text{terms}} c_\ell \, g_\ell^{(n_\ell)}(u, y)
        = \psi_0 + \sum_k b_k \delta(t - t_k)            \qquad (8)

is a list of :class:`Term` (a known function ``g_l`` of the input and output, its
derivative order ``n_l`` and its coefficient ``c_l``, known or named unknown). The model
order is ``n = max n_l``; ``psi_0`` (order ``n - 1``, support ``{0}``) gathers the
initial conditions and ``b_k`` the unknown, state-dependent impulse weights at the
unknown instants ``t_k``. The seed's ``a_j g_j^{(j)}`` is the special case of one term per
order; several terms of one order (the ball's ``g`` and ``-u/m``) are allowed here.
Unknown coefficients enter linearly; at least one coefficient is known (it fixes the scale
of the homogeneous equation).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

GFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]
ScalarGFunction = Callable[[float, float], float]


@dataclasses.dataclass(frozen=True)
class Term:
    """One term ``c g^{(order)}(u, y)`` of a class-(8) model.

    Attributes:
        label: Name of ``g`` (terms with the same label share their filtered signals).
        g: Vectorised function of ``(u, y)`` arrays, returning an array of the same shape.
        order: Derivative order ``>= 0`` applied to ``g`` in the model.
        coef: A known coefficient (float) or the name of an unknown one (str).
        scalar_g: The same function on plain floats, for the per-sample path (default:
            ``g`` on numpy scalars, converted to float; slower, same values).
    """

    label: str
    g: GFunction
    order: int
    coef: float | str
    scalar_g: ScalarGFunction | None = None

    def __post_init__(self) -> None:
        if isinstance(self.order, bool) or not isinstance(self.order, int) or self.order < 0:
            raise ValueError(f"order must be an integer >= 0, actual value: {self.order!r}")
        if isinstance(self.coef, str):
            if not self.coef.isidentifier():
                raise ValueError(f"an unknown's name must be an identifier: {self.coef!r}")
        elif not math.isfinite(float(self.coef)):
            raise ValueError(f"a known coefficient must be finite, actual value: {self.coef!r}")


@dataclasses.dataclass(frozen=True)
class ModelDescription:
    """A class-(8) model: its terms, hence its order and unknowns.

    Attributes:
        name: Model name (``"thermostat"``, ...).
        terms: The terms of the left-hand side.
        uses_input: Whether some ``g`` reads the input ``u``.
    """

    name: str
    terms: tuple[Term, ...]
    uses_input: bool = False

    def __post_init__(self) -> None:
        if not self.terms:
            raise ValueError("a model needs at least one term")
        if not any(not isinstance(t.coef, str) for t in self.terms):
            raise ValueError(
                f"model {self.name!r}: at least one coefficient must be known (it fixes the "
                "scale of the homogeneous equation)"
            )
        if not self.unknowns:
            raise ValueError(f"model {self.name!r} has no unknown coefficient to estimate")

    @property
    def order(self) -> int:
        """``n``, the highest derivative order."""
        return max(t.order for t in self.terms)

    @property
    def unknowns(self) -> tuple[str, ...]:
        """Names of the unknown coefficients, in order of first appearance."""
        names: list[str] = []
        for t in self.terms:
            if isinstance(t.coef, str) and t.coef not in names:
                names.append(t.coef)
        return tuple(names)

    @property
    def labels(self) -> tuple[str, ...]:
        """Distinct ``g`` labels, in order of first appearance."""
        out: list[str] = []
        for t in self.terms:
            if t.label not in out:
                out.append(t.label)
        return tuple(out)

    def g_of(self, label: str) -> GFunction:
        """The function ``g`` with this label."""
        return next(t.g for t in self.terms if t.label == label)

    def scalar_g_of(self, label: str) -> ScalarGFunction:
        """The function ``g`` with this label on plain floats ``(u, y) -> float``."""
        term = next(t for t in self.terms if t.label == label)
        if term.scalar_g is not None:
            return term.scalar_g
        g = term.g

        def scalar(u: float, y: float) -> float:
            return float(g(np.float64(u), np.float64(y)))

        return scalar

    def max_order(self, label: str) -> int:
        """Highest derivative order applied to ``g`` with this label."""
        return max(t.order for t in self.terms if t.label == label)

    def residual(self, values: dict[str, float]) -> str:
        """The model as text with the given coefficient values, for reports."""
        parts = []
        for t in self.terms:
            c = values.get(t.coef, t.coef) if isinstance(t.coef, str) else t.coef
            parts.append(f"{c:+.6g} d^{t.order}/dt^{t.order} [{t.label}]")
        return " ".join(parts) + " = sum_k b_k delta(t - t_k)"
