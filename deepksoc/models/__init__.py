"""Lifted models of the information state's dynamics: Ψ⁺ ≈ AΨ + Bu, or bilinear AΨ + B(Ψ)u."""

from deepksoc.models.bilinear import BilinearDMDFit, BilinearDMDModel, fit_bilinear_dmd
from deepksoc.models.deep import DeepKoopman
from deepksoc.models.dmd import OBSERVABLES, WELL_POSED_RIDGE, DMDFit, DMDModel, fit_dmd
from deepksoc.models.io import (
    MODEL_KINDS,
    gain_path_for,
    load_deep,
    load_gain,
    load_model,
    recorded_filter,
    recorded_system,
    save_gain,
    save_model,
)
from deepksoc.models.lifted import LiftedModel

__all__ = ["WELL_POSED_RIDGE", "DMDFit", "BilinearDMDFit", "LiftedModel", "DMDModel",
           "BilinearDMDModel", "DeepKoopman", "fit_dmd",
           "fit_bilinear_dmd", "OBSERVABLES", "MODEL_KINDS",
           "load_model", "load_deep", "recorded_filter", "recorded_system", "save_model", "save_gain",
           "load_gain",
           "gain_path_for"]
