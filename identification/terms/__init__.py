"""Models beyond the generalized errors: gravity compliance, joint transmission errors,
and the cross-validated choice between them (:mod:`.selection`)."""

from .compliance import GravityCompliance, Payload
from .harmonics import JointHarmonics
from .nongeometric import MODELS, NonGeometricModel, error_model_for, model_terms, nongeometric_elimination
from .term import TERMS, JointTerm, TermBasis, register_term

__all__ = [
    "MODELS",
    "TERMS",
    "GravityCompliance",
    "JointHarmonics",
    "JointTerm",
    "NonGeometricModel",
    "Payload",
    "TermBasis",
    "error_model_for",
    "model_terms",
    "nongeometric_elimination",
    "register_term",
]
