"""The symbolic latent model: one source of truth, torch = sympy = CasADi, exact JSON, LaTeX."""

from __future__ import annotations

import numpy as np
import pytest
import sympy
import torch
from helpers import KNOWN_ARCH, known_system_buffer

from symctl.surrogate import AESINDyC, Architecture, Surrogate
from symctl.symbolic import (
    LatentModel,
    from_sympy,
    symbols,
    to_latex,
    to_markdown,
    to_mathml,
    to_sympy,
    to_text,
)
from symctl.symbolic.to_casadi import evaluate, latent_jacobians, latent_map, sympy_to_casadi


@pytest.fixture(scope="module", params=[(2, 2), (3, 1), (6, 2)], ids=["2+2", "3+1", "6+2"])
def pair(request):
    n_x, n_u = request.param
    torch.manual_seed(n_x)
    model = AESINDyC(Architecture(10, 3, n_x, n_u, 8, 4)).double()
    with torch.no_grad():
        model.xi.normal_(0, 0.3)
        model.mask[1::3] = 0.0  # some removed terms
    return model, LatentModel.from_model(model, threshold=0.15)


def _points(latent, n=20, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, (n, latent.n_state)), rng.uniform(
        -1.5, 1.5, (n, latent.n_control)
    )


def test_torch_sympy_and_casadi_agree(pair):
    model, latent = pair
    z_x, z_u = _points(latent)
    with torch.no_grad():
        expected = model.latent_step(torch.from_numpy(z_x), torch.from_numpy(z_u)).numpy()
    np.testing.assert_allclose(latent.step(z_x, z_u), expected, rtol=1e-12, atol=1e-12)
    state, control = symbols(latent)
    f = sympy.lambdify([state, control], to_sympy(latent), "numpy")
    by_sympy = np.array([np.ravel(f(x, u)) for x, u in zip(z_x, z_u, strict=True)])
    np.testing.assert_allclose(by_sympy, expected, rtol=1e-12, atol=1e-12)
    F = latent_map(latent)
    by_casadi = np.array([evaluate(F, x, u)[0].ravel() for x, u in zip(z_x, z_u, strict=True)])
    np.testing.assert_allclose(by_casadi, expected, rtol=1e-12, atol=1e-12)


def test_jacobians_agree_with_sympy_and_finite_differences(pair):
    _, latent = pair
    z_x, z_u = _points(latent, n=5, seed=1)
    state, control = symbols(latent)
    rhs = to_sympy(latent)
    jac_x = sympy.lambdify([state, control], rhs.jacobian(state), "numpy")
    jac_u = sympy.lambdify([state, control], rhs.jacobian(control), "numpy")
    J = latent_jacobians(latent)
    h = 1e-6
    for x, u in zip(z_x, z_u, strict=True):
        A, B = evaluate(J, x, u)
        np.testing.assert_allclose(A, np.array(jac_x(x, u), float), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(B, np.array(jac_u(x, u), float), rtol=1e-12, atol=1e-12)
        fd = np.stack(
            [
                (latent.step(x + h * e, u) - latent.step(x - h * e, u)) / (2 * h)
                for e in np.eye(latent.n_state)
            ],
            axis=1,
        )
        np.testing.assert_allclose(A, fd, rtol=1e-6, atol=1e-8)


def test_json_round_trip_is_exact(pair):
    _, latent = pair
    again = LatentModel.from_json(latent.to_json())
    assert again == latent
    assert np.array_equal(again.coefficients, latent.coefficients)  # bitwise
    assert again.provenance == {"threshold": 0.15}
    with pytest.raises(ValueError, match="unknown keys"):
        LatentModel.from_dict({**latent.to_dict(), "extra": 1})


def _known():
    # 2 + 2 library: z1, z2, z1^2, z1 z2, z2^2, z1^3, z1^2 z2, z1 z2^2, z2^3, u1, u2
    exponents = [
        [1, 0, 0, 0],
        [0, 1, 0, 0],
        [2, 0, 0, 0],
        [1, 1, 0, 0],
        [0, 2, 0, 0],
        [3, 0, 0, 0],
        [2, 1, 0, 0],
        [1, 2, 0, 0],
        [0, 3, 0, 0],
        [0, 0, 1, 0],
        [0, 0, 0, 1],
    ]
    xi = np.zeros((11, 2))
    xi[0, 0], xi[3, 0], xi[9, 0] = 0.903, -0.6875, 0.5
    return LatentModel(np.array(exponents), xi, 2, 2)


def test_latex_of_a_known_model_and_of_a_zero_row():
    expected = (
        "\\begin{align}\n"
        "z_{x,1}(t+1) &= 0.903\\,z_{x,1}(t) - 0.688\\,z_{x,1}(t)\\,z_{x,2}(t)"
        " + 0.500\\,z_{u,1}(t) \\\\\n"
        "z_{x,2}(t+1) &= 0\n"
        "\\end{align}"
    )
    assert to_latex(_known()) == expected
    assert to_latex(_known(), precision=1, display_threshold=0.6).splitlines()[1] == (
        "z_{x,1}(t+1) &= 0.9\\,z_{x,1}(t) - 0.7\\,z_{x,1}(t)\\,z_{x,2}(t) \\\\"
    )
    assert to_text(_known()).splitlines()[1] == "z_{x,2}(t+1) = 0"
    assert to_markdown(_known()).count("$$") == 4


def test_a_fully_zero_model_prints_zeros():
    zero = LatentModel(_known().exponents, np.zeros((11, 2)), 2, 2)
    assert to_text(zero) == "z_{x,1}(t+1) = 0\nz_{x,2}(t+1) = 0"
    assert to_sympy(zero) == sympy.Matrix([0, 0])
    assert zero.active_terms == 0


def test_rational_coefficients_are_exact_and_translate_to_casadi():
    rhs = to_sympy(_known(), rational=True)
    z1 = symbols(_known())[0][0]
    assert rhs[0].as_coefficients_dict()[z1] == sympy.Rational(0.903)  # the float64, exactly
    import casadi

    x = casadi.SX.sym("x", 2)
    u = casadi.SX.sym("u", 2)
    state, control = symbols(_known())
    mapping = dict(zip(state + control, [x[0], x[1], u[0], u[1]], strict=True))
    f = casadi.Function("f", [x, u], [sympy_to_casadi(rhs[0], mapping)])
    z_x, z_u = np.array([0.3, -0.7]), np.array([1.1, 0.2])
    assert float(f(z_x, z_u)) == pytest.approx(_known().step(z_x, z_u)[0], rel=1e-15)
    with pytest.raises(TypeError, match="cannot translate"):
        sympy_to_casadi(sympy.sin(state[0]), mapping)


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match="coefficients"):
        LatentModel(_known().exponents, np.zeros((10, 2)), 2, 2)
    with pytest.raises(ValueError, match="exponents"):
        LatentModel(-_known().exponents, np.zeros((11, 2)), 2, 2)


@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "elu", "softmax", "identity"])
def test_exported_encoders_and_decoders_match_the_torch_mlps(activation):
    from symctl.symbolic.to_casadi import autoencoder_functions

    torch.manual_seed(0)
    model = AESINDyC(Architecture(12, 3, 2, 2, 7, 4, activation=activation)).double()
    model.set_normalisation(
        torch.randn(50, 12, dtype=torch.float64) * 2 + 1, torch.randn(50, 3, dtype=torch.float64)
    )
    rng = np.random.default_rng(0)
    for ae, width in ((model.state_ae, 12), (model.control_ae, 3)):
        encode, decode = autoencoder_functions(ae, "ae")
        x = rng.normal(size=(5, width))
        z = rng.normal(size=(5, ae.n_latent))
        with torch.no_grad():
            codes = ae.encode(torch.from_numpy(x)).numpy()
            decoded = ae.decode(torch.from_numpy(z)).numpy()
        for i in range(5):
            np.testing.assert_allclose(
                evaluate(encode, x[i])[0].ravel(), codes[i], rtol=1e-10, atol=1e-12
            )
            np.testing.assert_allclose(
                evaluate(decode, z[i])[0].ravel(), decoded[i], rtol=1e-10, atol=1e-12
            )


def test_the_threshold_sweep_is_monotone_and_leaves_the_surrogate_alone(tmp_path):
    from symctl.symbolic.sweep import coefficient_table, threshold_sweep

    buffer = known_system_buffer(20, seed=0)
    surrogate = Surrogate(KNOWN_ARCH, epochs=5, seed=0).fit(buffer)
    before = surrogate.model_.xi.detach().clone()
    thresholds = [0.0, 0.01, 0.05, 0.1, 0.3, 1.0, 10.0]
    for refit in (False, True):
        points = threshold_sweep(surrogate, buffer, thresholds, refit=refit)
        counts = [p["active_terms"] for p in points]
        assert counts == sorted(counts, reverse=True) and counts[0] == 22 and counts[-1] == 0
        assert all(np.isfinite(p["one_step_error"]) for p in points)
    assert torch.equal(surrogate.model_.xi, before)
    table = coefficient_table(LatentModel.from_model(surrogate.model_))
    assert table["terms"][:4] == ["z_{x,1}", "z_{x,2}", "z_{x,1}^{2}", "z_{x,1} z_{x,2}"]
    assert table["terms"][-1] == "z_{u,2}" and np.shape(table["values"]) == (11, 2)
    import matplotlib

    matplotlib.use("Agg")
    from symctl.symbolic.plots import plot_coefficients, plot_threshold_sweep

    for fig in (
        plot_coefficients(LatentModel.from_model(surrogate.model_)),
        plot_threshold_sweep(points),
    ):
        fig.savefig(tmp_path / "figure.png")
        assert (tmp_path / "figure.png").stat().st_size > 5000
    with pytest.raises(ValueError, match="at least one point"):
        plot_threshold_sweep([])


def test_sympy_round_trip_is_exact_and_its_casadi_equals_the_exponent_tables(pair):
    _, latent = pair
    for rational in (False, True):
        back = from_sympy(to_sympy(latent, rational=rational), latent)
        np.testing.assert_array_equal(back.exponents, latent.exponents)
        np.testing.assert_array_equal(back.coefficients, latent.coefficients)  # bitwise
        assert back.provenance == {**latent.provenance, "edited": True}
    # the CasADi map is built from the sympy expressions; the exponent table's own evaluation
    # (the library's monomials times the coefficients, in numpy) is the reference
    F = latent_map(latent)
    z_x, z_u = _points(latent, n=50, seed=3)
    by_casadi = np.array([evaluate(F, x, u)[0].ravel() for x, u in zip(z_x, z_u, strict=True)])
    by_table = latent.theta(z_x, z_u) @ latent.coefficients
    np.testing.assert_allclose(by_casadi, by_table, rtol=1e-12, atol=1e-12)


def test_mathml_is_sympys_with_the_terms_in_the_librarys_order():
    from xml.dom.minidom import parseString

    latent = _known()
    first, second = to_mathml(latent)
    numbers = [n.firstChild.data for n in parseString(first).getElementsByTagName("mn")]
    # z_{x,1}(t+1) = 0.903 z_{x,1}(t) - 0.688 z_{x,1}(t) z_{x,2}(t) + 0.500 z_{u,1}(t)
    assert numbers == ["1", "1", "0.903", "1", "0.688", "1", "2", "0.500", "1"]
    operators = [n.firstChild.data for n in parseString(first).getElementsByTagName("mo")]
    assert [o for o in operators if o in "+-="] == ["+", "=", "-", "+"]  # (t+1) =, -, +
    assert parseString(second).getElementsByTagName("mn")[-1].firstChild.data == "0"
    assert to_mathml(latent, precision=1, display_threshold=0.6)[0].count("<mn>0.5</mn>") == 0


def test_an_edited_model_keeps_the_change_and_a_new_term_needs_extend():
    latent = _known()
    (z1, z2), (u1, u2) = symbols(latent)
    rhs = to_sympy(latent)
    edited = [rhs[0] + sympy.Float(0.1) * z2, rhs[1]]  # one coefficient of the library
    changed = from_sympy(edited, latent)
    assert changed.coefficients[1, 0] == 0.1 and changed.active_terms == latent.active_terms + 1
    with pytest.raises(
        ValueError, match=r"outside the model.s library: z_\{x,2\} z_\{u,1\} \(pass extend"
    ):
        from_sympy([rhs[0], rhs[1] + 0.2 * z2 * u1], latent)
    extended = from_sympy([rhs[0], rhs[1] + 0.2 * z2 * u1 - 0.05], latent, extend=True)
    assert extended.n_terms == latent.n_terms + 2 and extended.coefficients[-1, 1] == -0.05
    z_x, z_u = _points(latent, n=5)
    expected = latent.step(z_x, z_u) + np.stack(
        [np.zeros(5), 0.2 * z_x[:, 1] * z_u[:, 0] - 0.05], axis=1
    )
    np.testing.assert_allclose(extended.step(z_x, z_u), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        evaluate(latent_map(extended), z_x[0], z_u[0])[0].ravel(), expected[0], atol=1e-12
    )
    for bad, match in (
        ([rhs[0]], "need 2 right-hand sides"),
        ([rhs[0], sympy.Symbol("k") * z1], "symbols outside the model: k"),
        ([rhs[0], sympy.sin(z1)], "not a polynomial"),
        ([rhs[0], sympy.I * z1], "not a finite real"),
        ([rhs[0], sympy.oo * z1], "not a finite real"),
        ([rhs[0], "z_{x,1}"], "is a string"),
    ):
        with pytest.raises(ValueError, match=match):
            from_sympy(bad, latent)
