r"""The latent model as sympy expressions, LaTeX, Markdown and plain text.

Built from the exponent table and the coefficients of a
:class:`~symctl.symbolic.latent_model.LatentModel`, never from strings. The LaTeX reads as
the paper's equations, one ``align`` row per latent state:

.. code-block:: latex

    \begin{align}
    z_{x,1}(t+1) &= 0.903\, z_{x,1}(t) - 0.121\, z_{x,1}(t) z_{x,2}(t) + 0.5\, z_{u,1}(t) \\
    z_{x,2}(t+1) &= 0
    \end{align}
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import sympy

from symctl.symbolic.latent_model import LatentModel

__all__ = [
    "from_sympy",
    "symbols",
    "term_name",
    "terms_table",
    "to_latex",
    "to_latex_document",
    "to_markdown",
    "to_mathml",
    "to_sympy",
    "to_text",
]


def symbols(model: LatentModel) -> tuple[list[sympy.Symbol], list[sympy.Symbol]]:
    """The symbols ``z_{x,1}, ...`` and ``z_{u,1}, ...`` (1-based, as in the paper)."""
    state = [sympy.Symbol(f"z_{{x,{i + 1}}}", real=True) for i in range(model.n_state)]
    control = [sympy.Symbol(f"z_{{u,{j + 1}}}", real=True) for j in range(model.n_control)]
    return state, control


def to_sympy(model: LatentModel, rational: bool = False) -> sympy.Matrix:
    """The right-hand sides as a ``(n_state, 1)`` sympy Matrix.

    Parameters
    ----------
    model : LatentModel
    rational : bool
        Exact rationals of the float64 coefficients instead of sympy Floats (15 digits).
    """
    state, control = symbols(model)
    variables = state + control
    monomials = [
        sympy.Mul(*(v ** int(e) for v, e in zip(variables, row, strict=True) if e))
        for row in model.exponents
    ]
    convert = sympy.Rational if rational else (lambda c: sympy.Float(c, 17))
    rows = []
    for j in range(model.n_state):
        terms = [
            convert(float(c)) * m
            for c, m in zip(model.coefficients[:, j], monomials, strict=True)
            if c != 0
        ]
        rows.append(sympy.Add(*terms))
    return sympy.Matrix(rows)


def from_sympy(
    expressions: Any, like: LatentModel, extend: bool = False, **provenance: Any
) -> LatentModel:
    """The latent model of edited right-hand sides, in the symbols of :func:`symbols`.

    The inverse of :func:`to_sympy`: ``from_sympy(to_sympy(m), m)`` has ``m``'s exponent
    table and coefficients exactly (to_sympy's 17-digit Floats and its rationals both round
    to the same float64). Each expression must be a polynomial in the latent states and
    controls with numeric coefficients.

    Parameters
    ----------
    expressions : sequence of sympy expressions, or a sympy Matrix
        One right-hand side per latent state of ``like``.
    like : LatentModel
        The model whose sizes, library (exponent table) and provenance the result keeps.
    extend : bool
        Append the terms that are not in ``like``'s library to the exponent table, instead
        of refusing them (a model with a new physics term; a constant term is a row of
        zeros).
    **provenance
        Added to ``like``'s provenance (which gets ``edited = True``).

    Raises
    ------
    ValueError
        If the number of expressions is not ``like.n_state``, an expression is not a
        polynomial in the latent symbols with numeric coefficients, or a term lies outside
        the library and ``extend`` is false.
    """
    rows = list(expressions)
    if len(rows) != like.n_state:
        raise ValueError(f"need {like.n_state} right-hand sides (one per state), got {len(rows)}")
    state, control = symbols(like)
    variables = state + control
    exponents = [tuple(int(e) for e in row) for row in like.exponents]
    terms: dict[tuple[int, ...], dict[int, float]] = {}
    for j, expr in enumerate(rows):
        if isinstance(expr, str):  # sympify would evaluate it as code
            raise ValueError(f"right-hand side {j + 1} is a string; pass a sympy expression")
        expr = sympy.sympify(expr, strict=True)
        unknown = expr.free_symbols - set(variables)
        if unknown:
            names = ", ".join(sorted(map(str, unknown)))
            raise ValueError(f"right-hand side {j + 1} has symbols outside the model: {names}")
        try:
            poly = sympy.Poly(sympy.expand(expr), *variables)
        except sympy.PolynomialError as err:
            raise ValueError(f"right-hand side {j + 1} is not a polynomial: {err}") from None
        for monomial, coefficient in poly.terms():
            if coefficient == 0:  # the zero polynomial's one term
                continue
            try:
                value = float(coefficient)
            except TypeError:  # complex, or not a number at all
                value = math.nan
            if not math.isfinite(value):
                raise ValueError(
                    f"right-hand side {j + 1}: coefficient {coefficient} is not a finite real"
                )
            terms.setdefault(tuple(monomial), {})[j] = value
    outside = [m for m in terms if m not in exponents]
    if outside and not extend:
        names = ", ".join(term_name(np.array(m), like.n_state) or "1" for m in outside)
        raise ValueError(
            f"terms outside the model's library: {names} (pass extend=True to add them)"
        )
    exponents += outside
    coefficients = np.zeros((len(exponents), like.n_state))
    index = {m: i for i, m in enumerate(exponents)}
    for monomial, columns in terms.items():
        for j, value in columns.items():
            coefficients[index[monomial], j] = value
    return LatentModel(
        exponents=np.array(exponents, dtype=np.int64),
        coefficients=coefficients,
        n_state=like.n_state,
        n_control=like.n_control,
        provenance={**like.provenance, "edited": True, **provenance},
    )


def term_name(row: np.ndarray, n_state: int, time: str = "", sep: str = " ") -> str:
    """LaTeX of one library term from its exponent row (``z_{x,1}^{2} z_{x,2}``).

    ``time`` follows every factor (``"(t)"`` in equations), ``sep`` joins the factors.
    """
    factors = []
    for k, e in enumerate(row):
        if e == 0:
            continue
        name = f"z_{{x,{k + 1}}}" if k < n_state else f"z_{{u,{k - n_state + 1}}}"
        power = f"^{{{e}}}" if e > 1 else ""
        factors.append(f"{name}{time}{power}")
    return sep.join(factors)


def _rhs(
    model: LatentModel,
    j: int,
    precision: int,
    display_threshold: float,
    time: str,
    sep: str,
    times: str,
) -> str:
    parts = []
    for c, row in zip(model.coefficients[:, j], model.exponents, strict=True):
        if c == 0 or abs(c) < display_threshold:
            continue
        sign = "-" if c < 0 else "+"
        value = f"{abs(c):.{precision}f}"
        name = term_name(row, model.n_state, time, sep)
        parts.append((sign, f"{value}{times}{name}" if name else value))
    if not parts:
        return "0"
    first_sign, first = parts[0]
    text = ("-" if first_sign == "-" else "") + first
    return text + "".join(f" {s} {t}" for s, t in parts[1:])


def to_latex(model: LatentModel, precision: int = 3, display_threshold: float = 0.0) -> str:
    """One ``align`` block, ``z_{x,j}(t+1) &= ...`` per latent state.

    ``display_threshold`` only hides small terms in the printout (the model is unchanged).
    """
    rows = [
        f"z_{{x,{j + 1}}}(t+1) &= "
        + _rhs(model, j, precision, display_threshold, "(t)", " ", "\\, ")
        for j in range(model.n_state)
    ]
    return "\\begin{align}\n" + " \\\\\n".join(rows) + "\n\\end{align}"


def to_markdown(model: LatentModel, precision: int = 3, display_threshold: float = 0.0) -> str:
    """The equations in ``$$`` blocks (GitHub renders them), one per latent state."""
    blocks = [
        f"$$\nz_{{x,{j + 1}}}(t+1) = "
        + _rhs(model, j, precision, display_threshold, "(t)", " ", "\\, ")
        + "\n$$"
        for j in range(model.n_state)
    ]
    return "\n\n".join(blocks)


def to_text(model: LatentModel, precision: int = 3, display_threshold: float = 0.0) -> str:
    """Plain text, one equation per line (``z_{x,1}(t+1) = 0.903 z_{x,1}(t) + ...``)."""
    return "\n".join(
        f"z_{{x,{j + 1}}}(t+1) = " + _rhs(model, j, precision, display_threshold, "(t)", "*", " ")
        for j in range(model.n_state)
    )


def to_latex_document(
    model: LatentModel, precision: int = 3, display_threshold: float = 0.0, title: str = ""
) -> str:
    """A complete LaTeX document (``article`` + ``amsmath``) holding :func:`to_latex`."""
    heading = f"\\section*{{{title}}}\n" if title else ""
    return (
        "\\documentclass{article}\n\\usepackage{amsmath}\n\\begin{document}\n"
        + heading
        + to_latex(model, precision, display_threshold)
        + "\n\\end{document}\n"
    )


def terms_table(model: LatentModel, display_threshold: float = 0.0) -> list[dict[str, Any]]:
    """The non-zero terms as records ``{"equation", "state", "term", "exponents", "coefficient"}``.

    ``equation`` is 1-based like the printed names; ``term`` is the term's LaTeX name
    (``"1"`` for the constant); coefficients are the full float64 values.
    """
    rows = []
    for j in range(model.n_state):
        for c, row in zip(model.coefficients[:, j], model.exponents, strict=True):
            if c == 0 or abs(c) < display_threshold:
                continue
            rows.append(
                {
                    "equation": j + 1,
                    "state": f"z_{{x,{j + 1}}}",
                    "term": term_name(row, model.n_state) or "1",
                    "exponents": [int(e) for e in row],
                    "coefficient": float(c),
                }
            )
    return rows


def _mathml_variable(kind: str, index: int, time: str) -> str:
    sub = f"<msub><mi>z</mi><mrow><mi>{kind}</mi><mo>,</mo><mn>{index}</mn></mrow></msub>"
    left, right = '<mo stretchy="false">(</mo>', '<mo stretchy="false">)</mo>'
    if time == "t":
        return f"{sub}{left}<mi>t</mi>{right}"
    return f"{sub}{left}<mi>t</mi><mo>+</mo><mn>1</mn>{right}"


def to_mathml(model: LatentModel, precision: int = 3, display_threshold: float = 0.0) -> list[str]:
    """One presentation-MathML ``<math display="block">`` element per latent equation.

    Browsers render MathML natively, so an HTML report shows the equations without any
    script or network access.
    """
    equations = []
    for j in range(model.n_state):
        parts: list[str] = []
        for c, row in zip(model.coefficients[:, j], model.exponents, strict=True):
            if c == 0 or abs(c) < display_threshold:
                continue
            factors = []
            for k, e in enumerate(row):
                if e == 0:
                    continue
                kind, index = ("x", k + 1) if k < model.n_state else ("u", k - model.n_state + 1)
                factor = _mathml_variable(kind, index, "t")
                if e > 1:
                    factor = f"<msup><mrow>{factor}</mrow><mn>{e}</mn></msup>"
                factors.append(factor)
            sign = "<mo>&#x2212;</mo>" if c < 0 else ("<mo>+</mo>" if parts else "")
            body = "<mo>&#x2062;</mo>".join([f"<mn>{abs(c):.{precision}f}</mn>", *factors])
            parts.append(sign + body)
        rhs = "".join(parts) or "<mn>0</mn>"
        lhs = _mathml_variable("x", j + 1, "t+1")
        equations.append(f'<math display="block"><mrow>{lhs}<mo>=</mo>{rhs}</mrow></math>')
    return equations
