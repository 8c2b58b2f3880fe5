"""Models beyond the generalized errors: gravity compliance, joint transmission errors,
and the cross-validated choice between them (:mod:`.selection`)."""

from .compliance import GravityCompliance, Payload
from .harmonics import JointHarmonics
from .nongeometric import MODELS, NonGeometricModel, error_model_for, model_terms, nongeometric_elimination

__all__ = [
    "MODELS",
    "GravityCompliance",
    "JointHarmonics",
    "NonGeometricModel",
    "Payload",
    "error_model_for",
    "model_terms",
    "nongeometric_elimination",
]
