r"""The latent model as sympy expressions, and through sympy's printers LaTeX, MathML and text.

:func:`to_sympy` builds the right-hand sides from the exponent table and the coefficients of
a :class:`~symctl.symbolic.latent_model.LatentModel`; :func:`from_sympy` takes (edited)
expressions back. Every printed form comes from those expressions through sympy's printers
(``sympy.latex``, the presentation-MathML and the string printer), with the project's
symbol names, the terms in the library's order and coefficients at a fixed number of
decimals. The LaTeX reads as the paper's equations, one ``align`` row per latent state:

.. code-block:: latex

    \begin{align}
    z_{x,1}(t+1) &= 0.903\,z_{x,1}(t) - 0.121\,z_{x,1}(t)\,z_{x,2}(t) + 0.500\,z_{u,1}(t) \\
    z_{x,2}(t+1) &= 0
    \end{align}
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import sympy
from sympy.printing.latex import LatexPrinter
from sympy.printing.mathml import MathMLPresentationPrinter
from sympy.printing.str import StrPrinter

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


def _shown(model: LatentModel, display_threshold: float) -> sympy.Matrix:
    """The right-hand sides without the terms below ``display_threshold`` (printing only)."""
    if display_threshold <= 0:
        return to_sympy(model)
    kept = np.where(np.abs(model.coefficients) < display_threshold, 0.0, model.coefficients)
    return to_sympy(replace(model, coefficients=kept))


class _ModelPrinting:
    """What the project's printers share: the library's order, fixed decimals.

    sympy orders the terms of a sum and the factors of a product by its own rules (``z_{u,1}``
    before ``z_{x,1}``); the equations read better in the order of the library (the exponent
    table) with the states before the controls, so a term's rank is its row in the table and
    a factor's its variable's place. Coefficients print with ``precision`` decimals (sympy's
    printers show every digit of a Float). A subclass says how a minus sign is put in front
    (``_minus``).
    """

    _print: Callable[..., Any]  # sympy's Printer, which the printers below also derive from

    def __init__(self, model: LatentModel, precision: int, **settings: Any) -> None:
        super().__init__(settings)  # type: ignore[call-arg]
        state, control = symbols(model)
        self._variables = state + control
        self._rank = {tuple(int(e) for e in row): i for i, row in enumerate(model.exponents)}
        self._precision = precision

    def _as_ordered_terms(self, expr: sympy.Expr, order: Any = None) -> list[sympy.Expr]:
        def rank(term: sympy.Expr) -> int:
            powers = term.as_coeff_Mul()[1].as_powers_dict()
            return self._rank.get(tuple(int(powers.get(v, 0)) for v in self._variables), -1)

        return sorted(sympy.Add.make_args(expr), key=rank)

    def _print_Mul(self, expr: sympy.Mul) -> Any:
        coefficient, rest = expr.as_coeff_Mul()
        if coefficient.is_negative:  # (-expr is a canonical product again, positive)
            return self._minus(self._print(-expr))

        def place(factor: sympy.Expr) -> int:
            base = factor.base if factor.is_Pow else factor
            return self._variables.index(base) if base in self._variables else -1

        factors = sorted(sympy.Mul.make_args(rest), key=place)
        args = factors if coefficient == 1 else [coefficient, *factors]
        if len(args) == 1:
            return self._print(args[0])
        return super()._print_Mul(sympy.Mul(*args, evaluate=False))  # type: ignore[misc]

    def _minus(self, printed: Any) -> Any:
        raise NotImplementedError

    def _decimals(self, value: sympy.Float) -> str:
        return f"{float(value):.{self._precision}f}"


class _LatexPrinter(_ModelPrinting, LatexPrinter):
    """``sympy.latex`` with the states and controls at ``(t)`` and fixed decimals."""

    def __init__(self, model: LatentModel, precision: int) -> None:
        state, control = symbols(model)
        names = {v: f"{v.name}(t)" for v in state + control}
        super().__init__(model, precision, symbol_names=names, mul_symbol="\\,", order="none")

    def _print_Float(self, expr: sympy.Float) -> str:
        return self._decimals(expr)

    def _minus(self, printed: str) -> str:
        return f"- {printed}"


class _TextPrinter(_ModelPrinting, StrPrinter):
    """sympy's plain-text printer with the states and controls at ``(t)``."""

    def __init__(self, model: LatentModel, precision: int) -> None:
        super().__init__(model, precision, order="none")

    def _minus(self, printed: str) -> str:
        return f"-{printed}"

    def _print_Symbol(self, expr: sympy.Symbol) -> str:
        return f"{expr.name}(t)"

    def _print_Float(self, expr: sympy.Float) -> str:
        return self._decimals(expr)


class _MathMLPrinter(_ModelPrinting, MathMLPresentationPrinter):
    """sympy's presentation-MathML printer with the paper's subscripted names at ``(t)``."""

    def __init__(self, model: LatentModel, precision: int) -> None:
        # invisible times; "old": sympy's MathML printer keeps the factors as given only then
        super().__init__(model, precision, mul_symbol="&#x2062;", order="old")
        state, control = symbols(model)
        self._names = {v: ("x", i + 1) for i, v in enumerate(state)}
        self._names.update({v: ("u", j + 1) for j, v in enumerate(control)})

    def _node(self, tag: str, *children: Any, text: str | None = None, **attributes: str) -> Any:
        node = self.dom.createElement(tag)
        for key, value in attributes.items():
            node.setAttribute(key, value)
        if text is not None:
            node.appendChild(self.dom.createTextNode(text))
        for child in children:
            node.appendChild(child)
        return node

    def variable(self, kind: str, index: int, time: str = "t") -> Any:
        """``z_{kind,index}(time)``: the subscript as a row, the parentheses not stretched."""
        subscript = self._node(
            "mrow",
            self._node("mi", text=kind),
            self._node("mo", text=","),
            self._node("mn", text=str(index)),
        )
        at = [self._node("mi", text="t")]
        if time == "t+1":
            at += [self._node("mo", text="+"), self._node("mn", text="1")]
        return self._node(
            "mrow",
            self._node("msub", self._node("mi", text="z"), subscript),
            self._node("mo", text="(", stretchy="false"),
            *at,
            self._node("mo", text=")", stretchy="false"),
        )

    def _print_Symbol(self, sym: sympy.Symbol, style: str = "plain") -> Any:
        return self.variable(*self._names[sym])

    def _print_Float(self, expr: sympy.Float) -> Any:
        return self._node("mn", text=self._decimals(expr))

    def _minus(self, printed: Any) -> Any:
        return self._node("mrow", self._node("mo", text="-"), printed)

    def equation(self, index: int, rhs: sympy.Expr) -> str:
        """``<math display="block">`` of ``z_{x,index}(t+1) = rhs``."""
        row = self._node(
            "mrow", self.variable("x", index, "t+1"), self._node("mo", text="="), self._print(rhs)
        )
        math = self._node("math", row, display="block")
        return math.toxml().encode("ascii", "xmlcharrefreplace").decode()


def _equations(printer: Any, model: LatentModel, display_threshold: float) -> list[str]:
    """Each right-hand side as ``printer`` prints it."""
    return [printer.doprint(rhs) for rhs in _shown(model, display_threshold)]


def to_latex(model: LatentModel, precision: int = 3, display_threshold: float = 0.0) -> str:
    """One ``align`` block, ``z_{x,j}(t+1) &= ...`` per latent state (``sympy.latex``).

    ``display_threshold`` only hides small terms in the printout (the model is unchanged).
    """
    rhs = _equations(_LatexPrinter(model, precision), model, display_threshold)
    rows = [f"z_{{x,{j + 1}}}(t+1) &= {r}" for j, r in enumerate(rhs)]
    return "\\begin{align}\n" + " \\\\\n".join(rows) + "\n\\end{align}"


def to_markdown(model: LatentModel, precision: int = 3, display_threshold: float = 0.0) -> str:
    """The equations in ``$$`` blocks (GitHub renders them), one per latent state."""
    rhs = _equations(_LatexPrinter(model, precision), model, display_threshold)
    return "\n\n".join(f"$$\nz_{{x,{j + 1}}}(t+1) = {r}\n$$" for j, r in enumerate(rhs))


def to_text(model: LatentModel, precision: int = 3, display_threshold: float = 0.0) -> str:
    """Plain text, one equation per line (``z_{x,1}(t+1) = 0.903*z_{x,1}(t) + ...``)."""
    rhs = _equations(_TextPrinter(model, precision), model, display_threshold)
    return "\n".join(f"z_{{x,{j + 1}}}(t+1) = {r}" for j, r in enumerate(rhs))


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


def to_mathml(model: LatentModel, precision: int = 3, display_threshold: float = 0.0) -> list[str]:
    """One presentation-MathML ``<math display="block">`` element per latent equation.

    Printed by sympy's MathML printer. Browsers render MathML natively, so an HTML report
    shows the equations without any script or network access.
    """
    printer = _MathMLPrinter(model, precision)
    rows = _shown(model, display_threshold)
    return [printer.equation(j + 1, rhs) for j, rhs in enumerate(rows)]
