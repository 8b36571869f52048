r"""The annihilation estimator over ``N`` streams, built from single estimators or a preset.

:class:`~.annihilation.AnnihilationEstimator` is itself the ``N``-stream estimator
(``n_streams``; :meth:`~.annihilation.AnnihilationEstimator.update_streams`). This
module keeps the batch construction that the vector env wrappers use: from ``N``
estimators that differ only in their known constants (:class:`BatchAnnihilationEstimator`)
or from a preset with per-stream constants (:meth:`BatchAnnihilationEstimator.from_preset`),
and ``update(y, u, active)`` for one sample of every stream.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence

from .annihilation import AnnihilationEstimator, BatchEstimate
from .modulating import ModulatingFunction, SmoothStep

__all__ = ["BatchAnnihilationEstimator", "BatchEstimate"]


def _alpha_key(alpha: ModulatingFunction | SmoothStep | None) -> tuple:
    """A value fingerprint of a modulating function (they compare by identity)."""
    if alpha is None:
        return (None,)
    if isinstance(alpha, SmoothStep):
        return ("step", alpha.rise, alpha.n, _alpha_key(alpha.times))
    return ("trig", alpha.omega, alpha.coeffs.tobytes())


def _config_key(est: AnnihilationEstimator) -> dict[str, object]:
    """What ``N`` streams must share: everything but the known constants."""
    c = est.config
    return {
        "dt": est.dt,
        "config.filt": c.filt,
        "config.row_delays": c.row_delays,
        "config.extra": c.extra,
        "config.alphas": tuple(_alpha_key(a) for a in c.alphas),
        "model.name": est.model.name,
        "model.uses_input": est.model.uses_input,
        "model terms (label, g, order, coef)": tuple(
            (t.label, t.g, t.order, t.coef) for t in est.model.terms
        ),
        "known unknowns": tuple(sorted(est.known)),
        "report": est.report,
        "identifiable_rtol": est.identifiable_rtol,
        "positive": est.positive,
        "switch gate": None if est.switch_gate is None else est.switch_gate.threshold,
    }


class BatchAnnihilationEstimator(AnnihilationEstimator):
    """``N`` independent streams of one estimator design, one kernel call per sample.

    Stream ``i`` gives the numbers of ``estimators[i]`` fed the same samples; the
    estimators fix the model, the filters, the sample period and the switch gate (shared)
    and each stream's known constants (values of the unknowns held fixed, e.g. the ball's
    ``m``; parameters of the model's ``g``, e.g. the rocking block's ``alpha``, ``g``).
    Their own state is neither used nor changed.

    Args:
        estimators: One estimator per stream (the same object may repeat).

    Raises:
        ValueError: If there are none, or they differ in anything but those constants.
    """

    def __init__(self, estimators: Sequence[AnnihilationEstimator]) -> None:
        ests = list(estimators)
        if not ests:
            raise ValueError("at least one estimator is needed, actual count: 0")
        for i, e in enumerate(ests):
            if not isinstance(e, AnnihilationEstimator):
                raise ValueError(f"estimator {i} is not an AnnihilationEstimator: {e!r}")
        key0 = _config_key(ests[0])
        for i, e in enumerate(ests[1:], 1):
            if e is ests[0]:
                continue
            for what, value in _config_key(e).items():
                if value != key0[what]:
                    raise ValueError(
                        f"estimator {i} differs from estimator 0 in {what}: "
                        f"{value!r} != {key0[what]!r}"
                    )
        first = ests[0]
        gate = None if first.switch_gate is None else first.switch_gate.threshold
        super().__init__(
            first.model, first.config, first.dt, known=first.known or None,
            report=first.report or None, identifiable_rtol=first.identifiable_rtol,
            switch_gate=gate, n_streams=len(ests), positive=first.positive,
        )  # fmt: skip
        for i, e in enumerate(ests):
            if e is not first and (e.known != first.known or e.known_of(0) != first.known_of(0)):
                self.set_known(i, e.known_of(0))

    def update(self, y, u=None, active=None) -> BatchEstimate:  # type: ignore[override]
        """One sample of every stream: :meth:`~.AnnihilationEstimator.update_streams`."""
        return self.update_streams(y, u, active)

    @classmethod
    def from_preset(
        cls,
        name: str,
        dt: float,
        num: int,
        dwell: float | None = None,
        known_per_env: Sequence[Mapping[str, float]] | None = None,
        **preset,
    ) -> BatchAnnihilationEstimator:
        """``num`` streams of a preset (:func:`~.presets.make_estimator`).

        Args:
            name: One of :data:`~.presets.MODELS`.
            dt: Sample period [s].
            num: Number of streams ``N`` >= 1.
            dwell: Lower bound on the dwell time [s] (default: the preset's).
            known_per_env: Per stream, the known constants (see :meth:`set_known`):
                values of unknowns held fixed (e.g. ``{"m": 1.2}`` for the ball with
                input; every stream must name the same ones) and the model's constants
                (e.g. ``{"alpha": 0.2, "g": 9.81}`` for the rocking block).
            **preset: Further arguments of :func:`~.presets.make_estimator` for all
                (``switch_gate`` defaults to the preset's gate, as in
                :func:`~.identify.identify` and :class:`~.online.OnlineIdentifier`).

        Returns:
            The batch estimator.
        """
        from .presets import make_estimator, model_description

        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise ValueError(f"num must be an integer >= 1, actual value: {num!r}")
        base = make_estimator(name, dt, dwell=dwell, **preset)
        if known_per_env is None:
            return cls([base] * num)
        known_per_env = list(known_per_env)
        if len(known_per_env) != num:
            raise ValueError(
                f"known_per_env must have one mapping per stream ({num}), actual length: "
                f"{len(known_per_env)}"
            )
        coef_names = set(base.model.unknowns) | {new for new, _ in base.report.values()}
        coefs = [{k: v for k, v in dict(d).items() if k in coef_names} for d in known_per_env]
        for i, c in enumerate(coefs):
            if set(c) != set(coefs[0]):
                raise ValueError(
                    f"known_per_env[{i}] holds the unknowns {sorted(c)} fixed, stream 0 "
                    f"{sorted(coefs[0])}: every stream must estimate the same unknowns"
                )
        known0 = {**(preset.pop("known", None) or {}), **coefs[0]}
        template = make_estimator(name, dt, dwell=dwell, known=known0 or None, **preset)
        batch = cls([template] * num)
        accepted = set(inspect.signature(model_description).parameters) - {"name", "with_input"}
        for i, d in enumerate(known_per_env):
            model_kw = {k: v for k, v in d.items() if k in accepted and k not in coef_names}
            if model_kw:  # the preset's own checks of its constants
                model_description(name, with_input=preset.get("with_input", False), **model_kw)
            batch.set_known(i, d)
        return batch
