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

import numpy as np

from . import _kernels as K

# The model functions g(u, y) the kernels know, by name: (code, parameter names).
G_FUNCTIONS = {
    "y": (K.G_Y, ()),
    "1": (K.G_ONE, ()),
    "-u": (K.G_NEG_U, ()),
    "u": (K.G_U, ()),
    "sin y": (K.G_SIN_Y, ()),
    "housner": (K.G_HOUSNER, ("alpha", "g")),
}


@dataclasses.dataclass(frozen=True)
class Term:
    """One term ``c g^{(order)}(u, y)`` of a class-(8) model.

    Attributes:
        label: Name of the signal (terms with the same label share their filtered signals).
        g: The function, a name of :data:`G_FUNCTIONS` (compiled in
            :func:`~._kernels.g_value`): ``"y"``, ``"1"``, ``"-u"``, ``"u"``,
            ``"sin y"``, ``"housner"`` (``sin(alpha sgn y - y) + (u / g) cos(alpha sgn y - y)``).
        order: Derivative order ``>= 0`` applied to ``g`` in the model.
        coef: A known coefficient (float) or the name of an unknown one (str).
        params: The function's parameters by name (``{"alpha": ..., "g": ...}`` for
            ``"housner"``).
    """

    label: str
    g: str
    order: int
    coef: float | str
    params: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.g not in G_FUNCTIONS:
            raise ValueError(f"g must be one of {sorted(G_FUNCTIONS)}, actual value: {self.g!r}")
        names = G_FUNCTIONS[self.g][1]
        if tuple(n for n, _ in self.params) != names:
            raise ValueError(f"g {self.g!r} takes the parameters {names}, actual: {self.params!r}")
        if isinstance(self.order, bool) or not isinstance(self.order, int) or self.order < 0:
            raise ValueError(f"order must be an integer >= 0, actual value: {self.order!r}")
        if isinstance(self.coef, str):
            if not self.coef.isidentifier():
                raise ValueError(f"an unknown's name must be an identifier: {self.coef!r}")
        elif not math.isfinite(float(self.coef)):
            raise ValueError(f"a known coefficient must be finite, actual value: {self.coef!r}")

    @property
    def code(self) -> int:
        """The kernel's code of ``g``."""
        return G_FUNCTIONS[self.g][0]

    def evaluate(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``g(u, y)`` on arrays of one shape (the kernel's arithmetic)."""
        y = np.asarray(y, dtype=np.float64)
        u = np.broadcast_to(np.asarray(u, dtype=np.float64), y.shape)
        p = [v for _, v in self.params] + [0.0, 0.0]
        flat = K.g_array(
            self.code, np.ascontiguousarray(u).reshape(-1), np.ascontiguousarray(y).reshape(-1),
            float(p[0]), float(p[1]),
        )  # fmt: skip
        return flat.reshape(y.shape)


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
        for t in self.terms:
            first = self._term_of(t.label)
            if (t.g, t.params) != (first.g, first.params):
                raise ValueError(
                    f"model {self.name!r}: the terms labelled {t.label!r} must share one g, "
                    f"actual values: {first.g!r} {first.params!r} and {t.g!r} {t.params!r}"
                )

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

    def _term_of(self, label: str) -> Term:
        return next(t for t in self.terms if t.label == label)

    def g_of(self, label: str):
        """The function ``g(u, y)`` with this label, on numpy arrays."""
        return self._term_of(label).evaluate

    def g_code_of(self, label: str) -> int:
        """The kernel's code of the function ``g`` with this label."""
        return self._term_of(label).code

    def g_params_of(self, label: str) -> tuple[float, float]:
        """The parameters of ``g`` with this label, padded to two (the kernel's)."""
        p = [float(v) for _, v in self._term_of(label).params] + [0.0, 0.0]
        return p[0], p[1]

    def g_param_names_of(self, label: str) -> tuple[str, ...]:
        """The names of the parameters of ``g`` with this label."""
        return tuple(n for n, _ in self._term_of(label).params)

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
