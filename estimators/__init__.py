"""Switch-agnostic estimators of impulsive plants (numpy/scipy only, no Gymnasium).

The annihilation method of the seed paper: multiply the model (8) by modulating
functions that vanish at 0, convolve with compactly supported filters shorter than the
dwell time, move every derivative onto the filters (eq. 22-24), and solve the resulting
pencil (eq. 26-28, 41-42) for the unknown coefficients, without knowing the switching
instants or the impulse sizes.
"""

from .annihilation import (
    AnnihilationEstimator,
    Estimate,
    EstimatorConfig,
    EstimatorInputError,
    RunResult,
)
from .filters import BSplineBank, BSplineFilter, FilterDesignError, bspline_bank
from .identify import Identification, identify
from .model import ModelDescription, Term
from .modulating import ModulatingFunction
from .presets import MODELS, make_estimator, model_description

__all__ = [
    "MODELS",
    "AnnihilationEstimator",
    "BSplineBank",
    "BSplineFilter",
    "Estimate",
    "EstimatorConfig",
    "EstimatorInputError",
    "FilterDesignError",
    "Identification",
    "ModelDescription",
    "ModulatingFunction",
    "RunResult",
    "Term",
    "bspline_bank",
    "identify",
    "make_estimator",
    "model_description",
]
