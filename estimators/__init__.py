"""Switch-agnostic estimators of impulsive plants (numpy/scipy, numba kernels; no Gymnasium).

The annihilation method of the seed paper: multiply the model (8) by modulating
functions that vanish at 0, convolve with compactly supported filters shorter than the
dwell time, move every derivative onto the filters (eq. 22-24), and solve the resulting
pencil (eq. 26-28, 41-42) for the unknown coefficients, without knowing the switching
instants or the impulse sizes; then the switches are detected and the whole record
refitted on its smooth segments (:func:`identify`), with an oracle, a naive fit and the
Cramér-Rao bound to compare against. :class:`OnlineIdentifier` runs stage 1 and the
switch detection sample by sample, as the env wrappers do.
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
from .online import OnlineEstimate, OnlineEventDetector, OnlineIdentifier
from .presets import MODELS, make_estimator, model_description
from .refine import (
    RefineError,
    SegmentFit,
    crlb,
    fit_segments,
    naive_fit,
    oracle_fit,
    switch_time_crlb,
)
from .segments import SegmentModel, segment_model
from .switching import (
    Detection,
    OnlineSwitchDetector,
    detect_switches,
    estimate_noise_std,
    level_crossings,
    velocity_reversals,
)

__all__ = [
    "MODELS",
    "AnnihilationEstimator",
    "BSplineBank",
    "BSplineFilter",
    "Detection",
    "Estimate",
    "EstimatorConfig",
    "EstimatorInputError",
    "FilterDesignError",
    "Identification",
    "ModelDescription",
    "ModulatingFunction",
    "OnlineEstimate",
    "OnlineEventDetector",
    "OnlineIdentifier",
    "OnlineSwitchDetector",
    "RefineError",
    "RunResult",
    "SegmentFit",
    "SegmentModel",
    "Term",
    "bspline_bank",
    "crlb",
    "detect_switches",
    "estimate_noise_std",
    "fit_segments",
    "identify",
    "level_crossings",
    "make_estimator",
    "model_description",
    "naive_fit",
    "oracle_fit",
    "segment_model",
    "switch_time_crlb",
    "velocity_reversals",
]
