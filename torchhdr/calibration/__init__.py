"""Camera response calibration: response LUTs, pixel sampling, Debevec & Malik (1997), Robertson et al. (2003),
Mitsunaga & Nayar (1999), response models."""

from .debevec import (
    CalibrateDebevec,
    calibrate_debevec,
    debevec_level_weights,
    finalize_log_response,
    isotonic_increasing,
    solve_debevec,
)
from .robertson import ROBERTSON_WEIGHTS, CalibrateRobertson, calibrate_robertson, robertson_level_weights
from .exposure import estimate_exposure_ratios, imf_log_ratios
from .mitsunaga_nayar import RATIO_UPDATES, CalibrateMitsunagaNayar, calibrate_mitsunaga_nayar, solve_mitsunaga_nayar
from .rank import (
    CalibrateLee,
    calibrate_lee,
    rank_polynomial,
    rank_polynomial_slope,
    resolve_ambiguity,
    second_condition_number,
    solve_rank,
)
from .badki import BADKI_IMFS, CalibrateBadki, badki_observations, calibrate_badki
from .models import (
    emor_forward,
    emor_lut,
    fit_emor,
    fit_polynomial,
    gamma_lut,
    polynomial_constrain,
    polynomial_lut,
    project_monotone,
)
from .response import ResponseLUT, apply_response, identity_response, invert_response
from .sampling import gather_samples, grid_points, sample_grid, sample_histogram, sample_random

__all__ = [
    "rank_polynomial",
    "rank_polynomial_slope",
    "second_condition_number",
    "solve_rank",
    "resolve_ambiguity",
    "calibrate_lee",
    "CalibrateLee",
    "BADKI_IMFS",
    "badki_observations",
    "calibrate_badki",
    "CalibrateBadki",
    "ResponseLUT",
    "apply_response",
    "invert_response",
    "identity_response",
    "grid_points",
    "sample_grid",
    "sample_random",
    "gather_samples",
    "sample_histogram",
    "debevec_level_weights",
    "solve_debevec",
    "finalize_log_response",
    "isotonic_increasing",
    "calibrate_debevec",
    "CalibrateDebevec",
    "ROBERTSON_WEIGHTS",
    "robertson_level_weights",
    "calibrate_robertson",
    "CalibrateRobertson",
    "estimate_exposure_ratios",
    "imf_log_ratios",
    "RATIO_UPDATES",
    "solve_mitsunaga_nayar",
    "calibrate_mitsunaga_nayar",
    "CalibrateMitsunagaNayar",
    "gamma_lut",
    "polynomial_lut",
    "polynomial_constrain",
    "fit_polynomial",
    "project_monotone",
    "emor_forward",
    "emor_lut",
    "fit_emor",
]

from .grossberg_nayar import (  # noqa: E402
    CalibrateGrossbergNayar,
    calibrate_grossberg_nayar,
    grossberg_nayar_imfs,
    invemor_lut,
    solve_grossberg_nayar,
)

__all__ += [
    "grossberg_nayar_imfs",
    "solve_grossberg_nayar",
    "invemor_lut",
    "calibrate_grossberg_nayar",
    "CalibrateGrossbergNayar",
]
