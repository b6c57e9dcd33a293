"""The sparse latent model as a symbolic system: data, sympy, LaTeX and CasADi."""

from symctl.symbolic.expressions import (
    from_sympy,
    symbols,
    terms_table,
    to_latex,
    to_latex_document,
    to_markdown,
    to_mathml,
    to_sympy,
    to_text,
)
from symctl.symbolic.latent_model import LatentModel

__all__ = [
    "LatentModel",
    "from_sympy",
    "symbols",
    "terms_table",
    "to_latex",
    "to_latex_document",
    "to_markdown",
    "to_mathml",
    "to_sympy",
    "to_text",
]
