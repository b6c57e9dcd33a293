"""The AE+SINDy-C surrogate: library, autoencoders, model, loss, fits, thresholding, env."""

from symctl.surrogate.autoencoder import ACTIVATIONS, Autoencoder
from symctl.surrogate.dmdc import DMDc
from symctl.surrogate.fit import FitResult, Surrogate, normalised_error
from symctl.surrogate.io import SurrogateFileError, load_model, save_model
from symctl.surrogate.library import PolynomialLibrary
from symctl.surrogate.losses import LossTerms, LossWeights, loss_terms
from symctl.surrogate.model import ARCHITECTURES, AESINDyC, Architecture
from symctl.surrogate.output_error import OutputErrorFit, OutputErrorResult, fit_output_error
from symctl.surrogate.threshold import ThresholdResult, sparsity_mask, threshold

__all__ = [
    "ACTIVATIONS",
    "ARCHITECTURES",
    "AESINDyC",
    "Architecture",
    "Autoencoder",
    "DMDc",
    "FitResult",
    "LossTerms",
    "LossWeights",
    "OutputErrorFit",
    "OutputErrorResult",
    "PolynomialLibrary",
    "Surrogate",
    "SurrogateFileError",
    "ThresholdResult",
    "fit_output_error",
    "load_model",
    "loss_terms",
    "normalised_error",
    "save_model",
    "sparsity_mask",
    "threshold",
]
