"""CasADi functions of the latent model, built from its sympy expressions (imports casadi lazily).

- :func:`latent_map` — ``F(z_x, z_u) -> z_x'``, the right-hand sides of
  :func:`~symctl.symbolic.expressions.to_sympy` translated by :func:`sympy_to_casadi` (sympy
  is the one symbolic form: the printed equations, an edited model and the functions the
  MPCs evaluate all come from it);
- :func:`latent_jacobians` — ``J(z_x, z_u) -> (A, B)`` with ``A = dF/dz_x``, ``B = dF/dz_u``;
- :func:`autoencoder_functions` — the trained encoder and decoder MLPs (with their input
  normalisation), so an optimiser can go from an observation to the latent state and back;
- :func:`sympy_to_casadi` — a tree walker for arbitrary sympy expressions (sums, products,
  integer powers, numbers, symbols), raising on anything else;
- :func:`generate_c` — C source of any of these functions (CasADi's code generator), to
  compile into a controller without Python.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import sympy

from symctl.symbolic.expressions import symbols, to_sympy
from symctl.symbolic.latent_model import LatentModel

__all__ = [
    "autoencoder_functions",
    "evaluate",
    "generate_c",
    "latent_jacobians",
    "latent_map",
    "sympy_to_casadi",
]


def _symbols(model: LatentModel) -> tuple[Any, Any]:
    import casadi

    return casadi.SX.sym("z_x", model.n_state), casadi.SX.sym("z_u", model.n_control)


def _map_expression(model: LatentModel, z_x: Any, z_u: Any) -> Any:
    """The latent map in CasADi: the sympy right-hand sides (:func:`to_sympy`), translated."""
    import casadi

    state, control = symbols(model)
    mapping = {v: z_x[i] for i, v in enumerate(state)}
    mapping.update({v: z_u[j] for j, v in enumerate(control)})
    return casadi.vertcat(*(sympy_to_casadi(rhs, mapping) for rhs in to_sympy(model)))


def latent_map(model: LatentModel, name: str = "F") -> Any:
    """``casadi.Function`` ``F(z_x, z_u) -> z_x'`` of the latent model."""
    import casadi

    z_x, z_u = _symbols(model)
    return casadi.Function(
        name, [z_x, z_u], [_map_expression(model, z_x, z_u)], ["z_x", "z_u"], ["z_next"]
    )


def latent_jacobians(model: LatentModel, name: str = "J") -> Any:
    """``casadi.Function`` ``J(z_x, z_u) -> (A, B)``, the Jacobians of the latent map."""
    import casadi

    z_x, z_u = _symbols(model)
    f = _map_expression(model, z_x, z_u)
    return casadi.Function(
        name,
        [z_x, z_u],
        [casadi.jacobian(f, z_x), casadi.jacobian(f, z_u)],
        ["z_x", "z_u"],
        ["A", "B"],
    )


def sympy_to_casadi(expr: sympy.Expr, mapping: Mapping[sympy.Symbol, Any]) -> Any:
    """Translate a sympy expression into CasADi, symbols replaced through ``mapping``.

    Numbers are converted exactly where float64 allows (rationals as ``p / q``).

    Raises
    ------
    TypeError
        For any node other than a number, a mapped symbol, a sum, a product or an integer
        power.
    """
    import casadi

    if isinstance(expr, sympy.Symbol):
        if expr not in mapping:
            raise TypeError(f"symbol {expr} has no CasADi counterpart in the mapping")
        return mapping[expr]
    if isinstance(expr, sympy.Integer):
        return casadi.SX(float(int(expr)))
    if isinstance(expr, sympy.Rational):
        return casadi.SX(float(expr.p)) / float(expr.q)
    if isinstance(expr, sympy.Float):
        return casadi.SX(float(expr))
    if isinstance(expr, sympy.Add):
        out = casadi.SX(0)
        for arg in expr.args:
            out = out + sympy_to_casadi(arg, mapping)
        return out
    if isinstance(expr, sympy.Mul):
        out = casadi.SX(1)
        for arg in expr.args:
            out = out * sympy_to_casadi(arg, mapping)
        return out
    if isinstance(expr, sympy.Pow) and expr.exp.is_Integer:
        return sympy_to_casadi(expr.base, mapping) ** int(expr.exp)
    raise TypeError(f"cannot translate {type(expr).__name__} ({expr}) to CasADi")


def evaluate(function: Any, *args: Any) -> list[np.ndarray]:
    """Call a CasADi function and return its outputs as numpy arrays."""
    out = function(*args)
    out = out if isinstance(out, tuple | list) else [out]
    return [np.array(o.full()) for o in out]


_ACTIVATIONS = {
    "sigmoid": lambda x: 1 / (1 + _casadi().exp(-x)),
    "tanh": lambda x: _casadi().tanh(x),
    "relu": lambda x: _casadi().fmax(x, 0),
    "elu": lambda x: _casadi().if_else(x > 0, x, _casadi().exp(x) - 1),
    "identity": lambda x: x,
    "softmax": lambda x: _casadi().exp(x) / _casadi().sum1(_casadi().exp(x)),
}


def _casadi() -> Any:
    import casadi

    return casadi


def _layer(x: Any, linear: Any) -> Any:
    casadi = _casadi()
    weight = casadi.DM(linear.weight.detach().double().numpy())
    bias = casadi.DM(linear.bias.detach().double().numpy())
    return casadi.mtimes(weight, x) + bias


def autoencoder_functions(autoencoder: Any, prefix: str) -> tuple[Any, Any]:
    """``encode`` and ``decode`` of a trained :class:`~symctl.surrogate.Autoencoder` in CasADi.

    The weights and the input normalisation are copied in float64, so the functions match
    the torch module evaluated in float64.

    Returns
    -------
    encode, decode : casadi.Function
        ``{prefix}_encode(x) -> z`` and ``{prefix}_decode(z) -> x``.
    """
    casadi = _casadi()
    act = _ACTIVATIONS[autoencoder.activation]
    mean = casadi.DM(autoencoder.mean.detach().double().numpy())
    scale = casadi.DM(autoencoder.scale.detach().double().numpy())
    x = casadi.SX.sym("x", autoencoder.n_in)
    z = casadi.SX.sym("z", autoencoder.n_latent)
    hidden = act(_layer((x - mean) / scale, autoencoder.encoder[0]))
    encode = casadi.Function(f"{prefix}_encode", [x], [_layer(hidden, autoencoder.encoder[2])])
    hidden = act(_layer(z, autoencoder.decoder[0]))
    decoded = mean + scale * _layer(hidden, autoencoder.decoder[2])
    return encode, casadi.Function(f"{prefix}_decode", [z], [decoded])


def generate_c(
    functions: Sequence[Any], directory: str | os.PathLike[str], name: str = "symctl_latent"
) -> Path:
    """Write C source ``{name}.c`` and header ``{name}.h`` of CasADi ``functions``.

    The file compiles on its own (``cc -shared -fPIC {name}.c -o {name}.so``) and follows
    CasADi's calling convention, so ``casadi.external(f.name(), "{name}.so")`` loads each
    function back. Returns the directory.
    """
    casadi = _casadi()
    if not name.isidentifier():
        raise ValueError(f"name must be a C identifier, got {name!r}")
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    generator = casadi.CodeGenerator(f"{name}.c", {"with_header": True})
    for function in functions:
        generator.add(function)
    generator.generate(str(path) + os.sep)
    return path
