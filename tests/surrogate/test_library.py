"""The polynomial library Θ: term count and order, values, gradients, serialisation, bad input."""

from __future__ import annotations

import doctest
import itertools
import json
import re
from math import comb

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from symctl.surrogate import library as library_module
from symctl.surrogate.library import PolynomialLibrary


def direct(lib, z_x, z_u):
    """Θ straight from the exponent table: prod_j z_j ** P_ij, in float64."""
    z = np.concatenate((np.asarray(z_x, np.float64), np.asarray(z_u, np.float64)), axis=-1)
    return np.prod(z[..., None, :] ** lib.exponents, axis=-1)


def blocks(lib):
    """Split the exponent table into its state, control and mixed blocks by the count formula."""
    n_s = comb(lib.n_state + lib.state_degree, lib.state_degree) - 1
    n_c = comb(lib.n_control + lib.control_degree, lib.control_degree) - 1 if lib.n_control else 0
    e = lib.exponents
    return e[:n_s], e[n_s : n_s + n_c], e[n_s + n_c :]


def test_two_states_two_controls_full_order():
    lib = PolynomialLibrary(2, 2)
    assert lib.n_terms == 11
    assert lib.names() == [
        "z_{x,1}",
        "z_{x,2}",
        "z_{x,1}^{2}",
        "z_{x,1} z_{x,2}",
        "z_{x,2}^{2}",
        "z_{x,1}^{3}",
        "z_{x,1}^{2} z_{x,2}",
        "z_{x,1} z_{x,2}^{2}",
        "z_{x,2}^{3}",
        "z_{u,1}",
        "z_{u,2}",
    ]
    assert lib.exponents.dtype == np.int64 and lib.exponents.shape == (11, 4)
    np.testing.assert_array_equal(lib.exponents[6], [2, 1, 0, 0])
    np.testing.assert_array_equal(lib.exponents[10], [0, 0, 0, 1])


def test_six_states_two_controls_count_and_ends():
    lib = PolynomialLibrary(6, 2)
    names = lib.names()
    assert lib.n_terms == len(names) == 85
    assert names[:7] == [f"z_{{x,{j}}}" for j in range(1, 7)] + ["z_{x,1}^{2}"]
    assert names[27] == "z_{x,1}^{3}"  # 6 linear + 21 quadratic terms come first
    assert names[-3:] == ["z_{x,6}^{3}", "z_{u,1}", "z_{u,2}"]


def test_three_states_one_control_full_order():
    lib = PolynomialLibrary(3, 1)
    x = "z_{{x,{}}}".format
    assert lib.names() == [
        *(x(1), x(2), x(3)),
        *(f"{x(1)}^{{2}}", f"{x(1)} {x(2)}", f"{x(1)} {x(3)}"),
        *(f"{x(2)}^{{2}}", f"{x(2)} {x(3)}", f"{x(3)}^{{2}}"),
        *(f"{x(1)}^{{3}}", f"{x(1)}^{{2}} {x(2)}", f"{x(1)}^{{2}} {x(3)}"),
        *(f"{x(1)} {x(2)}^{{2}}", f"{x(1)} {x(2)} {x(3)}", f"{x(1)} {x(3)}^{{2}}"),
        *(f"{x(2)}^{{3}}", f"{x(2)}^{{2}} {x(3)}", f"{x(2)} {x(3)}^{{2}}", f"{x(3)}^{{3}}"),
        "z_{u,1}",
    ]
    assert lib.n_terms == 20


@pytest.mark.parametrize(
    ("n_state", "n_control", "state_degree", "control_degree"),
    [(1, 0, 1, 0), (1, 1, 1, 1), (4, 3, 2, 2), (5, 1, 4, 1), (2, 2, 2, 3)],
)
def test_count_formula(n_state, n_control, state_degree, control_degree):
    lib = PolynomialLibrary(n_state, n_control, state_degree, control_degree)
    expected = comb(n_state + state_degree, state_degree) - 1
    expected += comb(n_control + control_degree, control_degree) - 1
    assert lib.n_terms == expected == len(lib.names())


def test_names_with_custom_formats():
    lib = PolynomialLibrary(1, 1, state_degree=2, cross_terms=True)
    assert lib.names(state="x_{}", control="u_{}") == ["x_1", "x_1^{2}", "u_1", "x_1 u_1"]


def test_exponents_are_read_only():
    lib = PolynomialLibrary(2, 1)
    with pytest.raises(ValueError, match="read-only"):
        lib.exponents[0, 0] = 5


def test_docstring_example_runs():
    assert doctest.testmod(library_module).failed == 0


@pytest.mark.parametrize("sizes", [(2, 2), (6, 2), (3, 1)])
@pytest.mark.parametrize("cross_terms", [False, True])
def test_values_match_the_exponent_table(sizes, cross_terms):
    lib = PolynomialLibrary(*sizes, cross_terms=cross_terms)
    rng = np.random.default_rng(0)
    z_x, z_u = rng.normal(size=(3, 5, sizes[0])), rng.normal(size=(3, 5, sizes[1]))
    expected = direct(lib, z_x, z_u)

    theta64 = lib(torch.from_numpy(z_x), torch.from_numpy(z_u))
    assert theta64.dtype == torch.float64 and theta64.shape == (3, 5, lib.n_terms)
    np.testing.assert_allclose(theta64.numpy(), expected, rtol=1e-12, atol=1e-14)

    theta32 = lib(torch.from_numpy(z_x).float(), torch.from_numpy(z_u).float())
    assert theta32.dtype == torch.float32
    np.testing.assert_allclose(theta32.numpy(), expected, rtol=1e-5, atol=1e-6)

    # numpy performs the same products in the same order: bitwise equal to torch
    np.testing.assert_array_equal(lib.evaluate_numpy(z_x, z_u), theta64.numpy())
    np.testing.assert_array_equal(
        lib.evaluate_numpy(z_x.astype(np.float32), z_u.astype(np.float32)), theta32.numpy()
    )
    # a single point without batch axes
    np.testing.assert_allclose(lib.evaluate_numpy(z_x[0, 0], z_u[0, 0]), expected[0, 0], 1e-12)


def test_numpy_dtypes():
    lib = PolynomialLibrary(2, 1)
    assert lib.evaluate_numpy(np.ones((4, 2), np.float32), np.ones((4, 1), np.float32)).dtype == (
        np.float32
    )
    ints = lib.evaluate_numpy([[1, 2]], [[3]])
    assert ints.dtype == np.float64
    np.testing.assert_array_equal(ints, direct(lib, [[1, 2]], [[3]]))


def test_no_controls():
    lib = PolynomialLibrary(2, 0, control_degree=0)
    assert lib.n_terms == 9 and lib.exponents.shape == (9, 2)
    z_x = torch.tensor([[2.0, 3.0]], dtype=torch.float64)
    theta = lib(z_x, torch.zeros((1, 0), dtype=torch.float64))
    np.testing.assert_array_equal(theta.numpy(), direct(lib, z_x.numpy(), np.zeros((1, 0))))


@pytest.mark.parametrize("cross_terms", [False, True])
def test_gradcheck(cross_terms):
    lib = PolynomialLibrary(2, 2, state_degree=3, control_degree=2, cross_terms=cross_terms)
    gen = torch.Generator().manual_seed(0)
    z_x = torch.randn(4, 2, dtype=torch.float64, generator=gen)
    z_u = torch.randn(4, 2, dtype=torch.float64, generator=gen)
    z_x[0, 0] = 0.0  # the derivative at a zero factor is where a ratio formula would fail
    z_u[1] = 0.0
    z_x.requires_grad_(True)
    z_u.requires_grad_(True)
    assert torch.autograd.gradcheck(lib, (z_x, z_u), eps=1e-6, atol=1e-8)
    assert torch.autograd.gradgradcheck(lib, (z_x, z_u), eps=1e-6, atol=1e-7)


def test_gradient_matches_the_analytic_jacobian():
    lib = PolynomialLibrary(3, 1, cross_terms=True)
    z = torch.tensor([0.7, -1.3, 0.4, 2.1], dtype=torch.float64)
    jac = torch.autograd.functional.jacobian(lambda v: lib(v[:3], v[3:]), z).numpy()
    e, zn = lib.exponents, z.numpy()
    for j in range(4):  # d/dz_j prod_k z_k^e_k = e_j z_j^(e_j - 1) prod_{k != j} z_k^e_k
        lowered = e.copy()
        lowered[:, j] = np.maximum(e[:, j] - 1, 0)
        np.testing.assert_allclose(jac[:, j], e[:, j] * np.prod(zn**lowered, axis=1), 1e-12)


def test_cross_terms():
    plain = PolynomialLibrary(2, 2)
    lib = PolynomialLibrary(2, 2, cross_terms=True)
    # degree 2: z_x,i z_u,k (2 * 2); degree 3 with one control factor: 3 quadratics * 2
    assert lib.n_terms == plain.n_terms + 4 + 6
    np.testing.assert_array_equal(lib.exponents[: plain.n_terms], plain.exponents)
    extra = lib.exponents[plain.n_terms :]
    assert (extra[:, :2].sum(axis=1) >= 1).all() and (extra[:, 2:].sum(axis=1) == 1).all()
    assert lib.names()[plain.n_terms] == "z_{x,1} z_{u,1}"
    assert lib.names()[-1] == "z_{x,2}^{2} z_{u,2}"
    assert PolynomialLibrary(3, 1, cross_terms=True).n_terms == 20 + 3 + 6


def _all_monomials(n_state, n_control, max_degree):
    n = n_state + n_control
    for row in itertools.product(range(max_degree + 1), repeat=n):
        s, c = sum(row[:n_state]), sum(row[n_state:])
        if 1 <= s + c <= max_degree:
            yield row, s, c


@settings(max_examples=60, deadline=None)
@given(
    n_state=st.integers(1, 3),
    n_control=st.integers(0, 2),
    state_degree=st.integers(1, 4),
    control_degree=st.integers(1, 3),
    cross_terms=st.booleans(),
)
def test_structure_properties(n_state, n_control, state_degree, control_degree, cross_terms):
    lib = PolynomialLibrary(n_state, n_control, state_degree, control_degree, cross_terms)
    e = lib.exponents
    assert e.shape == (lib.n_terms, n_state + n_control) and (e >= 0).all()
    assert len({tuple(r) for r in e.tolist()}) == lib.n_terms  # unique rows

    # each block holds exactly the monomials its definition admits (brute-force oracle)
    oracle: dict[str, set] = {"state": set(), "control": set(), "cross": set()}
    for row, s, c in _all_monomials(n_state, n_control, max(state_degree, control_degree)):
        if c == 0 and s <= state_degree:
            oracle["state"].add(row)
        elif s == 0 and c <= control_degree:
            oracle["control"].add(row)
        elif cross_terms and s > 0 and 0 < c <= control_degree and s + c <= state_degree:
            oracle["cross"].add(row)
    for name, block in zip(("state", "control", "cross"), blocks(lib), strict=True):
        assert {tuple(r) for r in block.tolist()} == oracle[name], name
        degrees = block.sum(axis=1)
        assert (np.diff(degrees) >= 0).all(), f"{name} block is not graded"
        # combinations_with_replacement order is strictly decreasing lexicographic order of
        # the exponent rows within one degree
        for a, b in itertools.pairwise(block.tolist()):
            assert sum(a) < sum(b) or a > b, f"{name} block: {a} before {b}"

    rng = np.random.default_rng(1)
    z_x, z_u = rng.normal(size=(2, n_state)), rng.normal(size=(2, n_control))
    theta = lib(torch.from_numpy(z_x), torch.from_numpy(z_u)).numpy()
    np.testing.assert_allclose(theta, direct(lib, z_x, z_u), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("cross_terms", [False, True])
def test_dict_round_trip_through_json(cross_terms):
    lib = PolynomialLibrary(3, 2, state_degree=2, control_degree=2, cross_terms=cross_terms)
    data = json.loads(json.dumps(lib.to_dict()))
    assert set(data) == {
        "n_state",
        "n_control",
        "state_degree",
        "control_degree",
        "cross_terms",
        "exponents",
    }
    back = PolynomialLibrary.from_dict(data)
    assert back.to_dict() == lib.to_dict()
    assert repr(back) == repr(lib)
    np.testing.assert_array_equal(back.exponents, lib.exponents)
    assert back.names() == lib.names()


def _tampered(change):
    data = json.loads(json.dumps(PolynomialLibrary(2, 1).to_dict()))
    change(data)
    return data


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["exponents"].reverse(), "differ.*term 0"),
        (lambda d: d["exponents"][4].__setitem__(0, 3), "differ.*term 4"),
        (lambda d: d["exponents"].pop(), "shape"),
        (lambda d: d["exponents"][0].append(0), "shape"),
        (lambda d: d["exponents"][0].pop(), "shape"),  # ragged
        (lambda d: d.__setitem__("exponents", [[0.0] * 3] * 10), "ints"),
        (lambda d: d.__setitem__("state_degree", 2), "differ|shape"),
        (lambda d: d.__setitem__("cross_term", True), "unknown key 'cross_term'.*'cross_terms'"),
        (lambda d: d.pop("n_control"), "lacks.*n_control"),
        (lambda d: d.__setitem__("state_degree", "3"), "state_degree must be an int"),
        (lambda d: d.__setitem__("cross_terms", 1), "cross_terms must be a bool"),
        (lambda d: d.__setitem__("n_state", 0), "n_state must be >= 1"),
    ],
)
def test_from_dict_rejects_bad_data(change, message):
    with pytest.raises(ValueError, match=message):
        PolynomialLibrary.from_dict(_tampered(change))


@pytest.mark.parametrize(
    ("shape_x", "shape_u"),
    [((5, 3), (5, 2)), ((5, 2), (5, 1)), ((5, 2), (4, 2)), ((2,), (1, 2)), ((), (2,))],
)
def test_bad_input_shapes(shape_x, shape_u):
    lib = PolynomialLibrary(2, 2)
    pattern = rf"expected .*\(\.\.\., 2\).*received {re.escape(str(shape_x))}"
    with pytest.raises(ValueError, match=pattern):
        lib(torch.zeros(shape_x), torch.zeros(shape_u))
    with pytest.raises(ValueError, match=pattern):
        lib.evaluate_numpy(np.zeros(shape_x), np.zeros(shape_u))


def test_bad_input_dtypes():
    lib = PolynomialLibrary(2, 2)
    with pytest.raises(TypeError, match="float32 and torch.float64"):
        lib(torch.zeros(3, 2), torch.zeros(3, 2, dtype=torch.float64))
    with pytest.raises(TypeError, match="floating"):
        lib(torch.zeros(3, 2, dtype=torch.int64), torch.zeros(3, 2, dtype=torch.int64))


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"n_state": 0, "n_control": 1}, ValueError, "n_state must be >= 1"),
        ({"n_state": 2, "n_control": -1}, ValueError, "n_control must be >= 0"),
        ({"n_state": 2, "n_control": 1, "state_degree": 0}, ValueError, "state_degree"),
        ({"n_state": 2, "n_control": 1, "control_degree": 0}, ValueError, "n_control >= 1"),
        ({"n_state": 2.0, "n_control": 1}, TypeError, "n_state must be an int"),
        ({"n_state": True, "n_control": 1}, TypeError, "n_state must be an int"),
        ({"n_state": 2, "n_control": 1, "cross_terms": "yes"}, TypeError, "cross_terms"),
    ],
)
def test_bad_arguments(kwargs, error, message):
    with pytest.raises(error, match=message):
        PolynomialLibrary(**kwargs)


@pytest.mark.parametrize("n_state", [1, 2, 4, 8])
def test_the_energy_conditions_are_those_of_z_dot_q_vanishing(n_state):
    """Xi in the conditions' null space: z' q(z) = 0 for every z; one outside it: not."""
    lib = PolynomialLibrary(n_state, 2, state_degree=2, control_degree=1)
    conditions = lib.energy_constraints()
    assert conditions.shape == (comb(n_state + 2, 3), lib.n_terms * n_state)
    assert np.linalg.matrix_rank(conditions) == len(conditions)  # independent
    quadratic = (lib.exponents[:, :n_state].sum(1) == 2) & (lib.exponents[:, n_state:].sum(1) == 0)
    # only the quadratic state entries are conditioned
    touched = conditions.reshape(len(conditions), lib.n_terms, n_state).any(axis=(0, 2))
    assert np.array_equal(touched, quadratic)
    rng = np.random.default_rng(n_state)
    _, _, vt = np.linalg.svd(conditions)
    xi = (vt[len(conditions) :].T @ rng.normal(size=len(vt) - len(conditions))).reshape(
        lib.n_terms, n_state
    )
    xi[~quadratic] = rng.normal(size=(int((~quadratic).sum()), n_state))  # free elsewhere
    z, u = rng.normal(size=(50, n_state)), rng.normal(size=(50, 2))
    q = lib.evaluate_numpy(z, u)[:, quadratic] @ xi[quadratic]
    assert np.abs((z * q).sum(1)).max() < 1e-12 * np.abs(q).max() * np.abs(z).max() + 1e-15
    other = rng.normal(size=xi.shape)
    q_other = lib.evaluate_numpy(z, u)[:, quadratic] @ other[quadratic]
    assert np.abs((z * q_other).sum(1)).max() > 1e-3


def test_no_energy_conditions_without_quadratic_state_terms():
    assert PolynomialLibrary(3, 1, state_degree=1).energy_constraints().shape == (0, 12)
