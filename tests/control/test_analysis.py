"""Equilibria and linear analysis of latent plants with known answers."""

from __future__ import annotations

import json

import casadi
import numpy as np
import pytest
import scipy.linalg

from symctl.control import LatentPlant
from symctl.control.analysis import (
    LatentRegion,
    analyse,
    analyse_equilibrium,
    closed_loop_jacobian,
    find_equilibria,
    latent_region,
)
from symctl.symbolic import LatentModel

# exponent columns: z1, z2, u
Z1, Z1_CUBED, Z1_SQUARED, Z2, U, ONE = (
    [1, 0, 0],
    [3, 0, 0],
    [2, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [0, 0, 0],
)


def _plant(terms, q=1.0, r=0.1, **kwargs):
    """An identity plant from {exponent row: (coefficient of z1+, coefficient of z2+)}."""
    exponents = [row for row, _ in terms]
    coefficients = [c for _, c in terms]
    latent = LatentModel(np.array(exponents), np.array(coefficients, float), 2, 1)
    return LatentPlant.identity(latent, [-1.0], [1.0], q, r, **kwargs)


@pytest.fixture(scope="module")
def cubic():
    """z1+ = 1.5 z1 - 0.5 z1^3, z2+ = 0.5 z2 + 0.2 u: equilibria (0, 0), (+-1, 0) at u = 0.

    dG/dz = diag(1.5 - 1.5 z1^2, 0.5): (0, 0) is unstable (radius 1.5), (+-1, 0) stable
    (eigenvalues 0 and 0.5). The input never reaches z1.
    """
    return _plant([(Z1, (1.5, 0)), (Z1_CUBED, (-0.5, 0)), (Z2, (0, 0.5)), (U, (0, 0.2))])


A_LIN = np.array([[1.1, 0.3], [-0.2, 0.9]])  # not symmetric, unstable (radius ~1.0)
B_LIN = np.array([[0.0], [1.0]])


@pytest.fixture(scope="module")
def linear():
    """z+ = A z + B u with a non-symmetric, open-loop unstable A; equilibrium z = 0."""
    return _plant(
        [(Z1, (A_LIN[0, 0], A_LIN[1, 0])), (Z2, (A_LIN[0, 1], A_LIN[1, 1])), (U, B_LIN[:, 0])],
        q=2.0,
        r=0.5,
    )


# -- equilibria ------------------------------------------------------------------------------


def test_cubic_map_has_exactly_the_known_equilibria(cubic):
    found = find_equilibria(cubic, region=([-2, -2], [2, 2]), target=[0.9, 0.0])
    z = np.array([e.z for e in found])
    np.testing.assert_allclose(z, [[1, 0], [0, 0], [-1, 0]], atol=1e-8)  # by distance
    assert [e.distance for e in found] == sorted(e.distance for e in found)
    assert all(e.residual < 1e-10 and e.hits >= 1 for e in found)
    np.testing.assert_array_equal(found[0].u, [0.0])


def test_stability_labels_and_spectral_radii(cubic):
    result = analyse(cubic, region=([-2, -2], [2, 2]))
    by_z1 = {round(float(a.z[0])): a for a in result.equilibria}
    assert sorted(by_z1) == [-1, 0, 1]
    assert not by_z1[0].stable
    assert by_z1[0].spectral_radius == pytest.approx(1.5, abs=1e-8)
    np.testing.assert_allclose(by_z1[0].eigenvalues, [1.5, 0.5], atol=1e-8)
    for z1 in (-1, 1):
        assert by_z1[z1].stable
        assert by_z1[z1].spectral_radius == pytest.approx(0.5, abs=1e-8)
        np.testing.assert_allclose(by_z1[z1].eigenvalues, [0.5, 0.0], atol=1e-8)
    assert result.fallback is None and result.fallback_reason is None
    assert result.linearisation is result.equilibria[0]  # nearest the encoded target 0
    np.testing.assert_allclose(result.linearisation.z, [0, 0], atol=1e-12)


def test_same_seed_gives_the_same_equilibria(cubic):
    runs = [find_equilibria(cubic, n_starts=16, seed=3) for _ in range(2)]
    assert len(runs[0]) == len(runs[1]) > 0
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a.z, b.z)
        assert (a.residual, a.hits) == (b.residual, b.hits)


def test_region_filters_the_roots(cubic):
    found = find_equilibria(cubic, region=LatentRegion([0.5, -1], [2, 1]))
    assert len(found) == 1
    np.testing.assert_allclose(found[0].z, [1, 0], atol=1e-10)


def test_latent_region_is_the_widened_bounding_box():
    states = np.array([[0.0, 1.0], [2.0, 1.0], [1.0, 1.0]])
    box = latent_region(states, margin=0.1)
    np.testing.assert_allclose(box.lower, [-0.2, 0.9])  # zero width: widened by the margin
    np.testing.assert_allclose(box.upper, [2.2, 1.1])
    assert box.contains([0.0, 1.0]) and not box.contains([3.0, 1.0])
    with pytest.raises(ValueError, match="ordered"):
        LatentRegion([1.0], [0.0])


# -- ranks -----------------------------------------------------------------------------------


def test_ranks_full_and_deficient(cubic, linear):
    full = analyse_equilibrium(linear, [0, 0])
    assert (full.ctrb_rank, full.obsv_rank) == (2, 2) and full.controllable and full.observable
    # z1 evolves alone in the cubic map: the input never reaches it
    deficient = analyse_equilibrium(cubic, [1, 0])
    assert deficient.ctrb_rank == 1 and not deficient.controllable
    assert deficient.obsv_rank == 2  # C = decoder Jacobian = identity
    # observe z2 only when z2 does not depend on z1: z1 is unobservable
    upper = _plant([(Z1, (1.1, 0)), (Z2, (0.3, 0.9)), (U, (0, 1))])
    assert analyse_equilibrium(upper, [0, 0], observation=[[0.0, 1.0]]).obsv_rank == 1
    assert analyse_equilibrium(upper, [0, 0], observation=[[1.0, 0.0]]).obsv_rank == 2


def test_observation_defaults_to_the_decoder_jacobian(cubic):
    z = casadi.SX.sym("z", 2)
    decode = casadi.Function("decode", [z], [casadi.vertcat(2 * z[0] + z[1], z[0] * z[1] ** 2)])
    plant = LatentPlant(
        cubic.latent,
        cubic.encode_state,
        decode,
        cubic.encode_control,
        cubic.action_low,
        cubic.action_high,
        1.0,
        0.1,
        np.zeros((1, 2)),
        np.zeros(1),
    )
    result = analyse_equilibrium(plant, [1.0, 0.5], dt=0.1)
    np.testing.assert_allclose(result.C, [[2.0, 1.0], [0.25, 1.0]], atol=1e-14)
    np.testing.assert_allclose(result.system.C, result.C)
    assert result.system.dt == 0.1
    np.testing.assert_allclose(result.Q, result.C.T @ result.C, atol=1e-14)  # q = 1


# -- LQR and Lyapunov ------------------------------------------------------------------------


def test_lqr_gain_matches_the_riccati_solution(linear):
    result = analyse_equilibrium(linear, [0, 0])
    q, r = 2.0 * np.eye(2), 0.5 * np.eye(1)
    np.testing.assert_allclose(result.A, A_LIN, atol=1e-14)
    np.testing.assert_allclose(result.B, B_LIN, atol=1e-14)
    s = scipy.linalg.solve_discrete_are(A_LIN, B_LIN, q, r)
    k = np.linalg.solve(r + B_LIN.T @ s @ B_LIN, B_LIN.T @ s @ A_LIN)
    assert result.lqr_failure is None
    np.testing.assert_allclose(result.lqr_gain, k, rtol=1e-9, atol=1e-12)
    a_cl = A_LIN - B_LIN @ k
    np.testing.assert_allclose(
        np.sort_complex(result.closed_loop_eigenvalues), np.sort_complex(np.linalg.eigvals(a_cl))
    )
    assert result.spectral_radius > 1 > result.closed_loop_spectral_radius


def test_lyapunov_matrix_solves_the_closed_loop_equation(linear):
    import control

    result = analyse_equilibrium(linear, [0, 0])
    a_cl = result.A - result.B @ result.lqr_gain
    assert not np.allclose(a_cl, a_cl.T)  # else the transpose would not matter
    p, q = result.lyapunov, result.Q
    assert np.linalg.norm(a_cl.T @ p @ a_cl - p + q) < 1e-10
    assert result.lyapunov_residual < 1e-10 and result.lyapunov_failure is None
    assert np.all(np.linalg.eigvalsh((p + p.T) / 2) > 0)
    wrong = control.dlyap(a_cl, q)  # solves A X A^T - X + Q = 0 instead
    assert np.linalg.norm(a_cl.T @ wrong @ a_cl - wrong + q) > 1e-3


def test_unstabilisable_point_records_a_reason(cubic):
    result = analyse_equilibrium(cubic, [0, 0])  # z1 mode 1.5, unreachable
    assert result.lqr_gain is None and "not stabilisable" in result.lqr_failure
    assert result.lyapunov is None and result.lyapunov_failure == "no LQR gain"
    data = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert data["lqr_gain"] is None and data["closed_loop_spectral_radius"] is None


def test_stabilisable_but_uncontrollable_point_gets_a_gain(cubic):
    result = analyse_equilibrium(cubic, [-1, 0])  # the unreachable z1 mode is 0: stable
    assert result.lqr_gain is not None and result.closed_loop_spectral_radius < 1
    assert result.lyapunov_residual < 1e-10


# -- no equilibrium --------------------------------------------------------------------------


def test_no_equilibrium_falls_back_to_the_encoded_target():
    # z1+ = z1 + 1 + 0.1 z1^2 has no fixed point; z2+ = 0.5 z2 + u
    plant = _plant(
        [(ONE, (1, 0)), (Z1, (1, 0)), (Z1_SQUARED, (0.1, 0)), (Z2, (0, 0.5)), (U, (0, 1))]
    )
    result = analyse(plant, region=([-3, -3], [3, 3]), n_starts=16)
    assert result.equilibria == ()
    assert result.rootfinder_failures == 17  # 16 Sobol starts and the target
    assert "no equilibrium" in result.fallback_reason
    np.testing.assert_allclose(result.fallback.z, [0, 0])
    assert result.fallback.residual == pytest.approx(1.0)
    assert result.linearisation is result.fallback
    text = json.dumps(result.to_dict(), allow_nan=False)
    data = json.loads(text)
    assert data["equilibria"] == [] and data["rootfinder_failures"] == 17
    assert data["fallback"]["residual"] == pytest.approx(1.0)
    assert data["fallback"]["reason"] == result.fallback_reason


def test_a_conserved_coordinate_gives_a_family_of_equilibria_with_eigenvalue_one():
    # z1+ = z1 + 0.3 u (conserved at u = 0), z2+ = 0.5 z2 + 0.1 z1 - 0.2 z1^2 + u
    terms = [(Z1, (1, 0.1)), (Z1_SQUARED, (0, -0.2)), (Z2, (0, 0.5)), (U, (0.3, 1))]
    plant = _plant(terms)
    assert plant.latent.conserved_states == (0,)
    result = analyse(plant, target=[0.5, 0.0], region=([-2, -2], [2, 2]), n_starts=16)
    assert result.conserved_states == (0,)
    assert result.rootfinder_failures == 0
    (point,) = result.equilibria  # held at the target's z1 = 0.5: z2 = (0.05 - 0.05) / 0.5
    np.testing.assert_allclose(point.z, [0.5, 0.0], atol=1e-12)
    assert 1.0 in point.eigenvalues.real.tolist()  # exactly
    # not stable (an eigenvalue 1), but the rest of the spectrum is z2's own 0.5
    assert not point.stable and point.conserved_states == (0,)
    assert point.reduced_spectral_radius == pytest.approx(0.5, abs=1e-12)
    data = json.loads(json.dumps(result.to_dict()))
    assert data["conserved_states"] == [0]
    assert data["equilibria"][0]["reduced_spectral_radius"] == pytest.approx(0.5, abs=1e-12)
    # at a command whose control term does not vanish z1 drifts: no equilibrium at all
    drifting = analyse(plant, u=[0.5], target=[0.5, 0.0], n_starts=8)
    assert drifting.conserved_states == () and drifting.equilibria == ()
    # a coordinate whose own coefficient is not exactly 1 is not conserved
    leaky = _plant([(Z1, (1 - 1e-12, 0)), (Z2, (0, 0.5)), (U, (0.3, 1))])
    assert leaky.latent.conserved_states == ()
    assert analyse_equilibrium(leaky, [0.0, 0.0]).reduced_spectral_radius is None


def test_region_without_roots_reports_them_outside(cubic):
    result = analyse(cubic, region=([5, 5], [6, 6]), n_starts=8)
    assert result.equilibria == () and result.outside_region > 0
    assert result.fallback is not None
    assert set(result.to_dict()) >= {"equilibria", "fallback", "reference_control", "region"}


def test_to_dict_follows_the_schema(cubic):
    data = json.loads(json.dumps(analyse(cubic).to_dict(), allow_nan=False))
    first = data["equilibria"][0]
    for key in ("z", "u", "eigenvalues", "spectral_radius", "stable", "ctrb_rank", "obsv_rank"):
        assert key in first
    assert "lqr_gain" in first and "closed_loop_spectral_radius" in first
    assert first["eigenvalues"] == [[1.5, 0.0], [0.5, 0.0]]
    assert data["reference_control"] == [0.0] and data["n_starts"] == 64
    assert data["region"] == {"lower": [-2.0, -2.0], "upper": [2.0, 2.0]}


# -- a closed loop with a policy -------------------------------------------------------------


def test_closed_loop_jacobian_of_linear_feedback(linear):
    k = analyse_equilibrium(linear, [0, 0]).lqr_gain
    result = closed_loop_jacobian(linear, lambda y: -k @ y, [0.3, -0.2])
    np.testing.assert_allclose(result.jacobian, A_LIN - B_LIN @ k, atol=1e-6)
    assert result.stable and result.spectral_radius < 1
    assert result.step == pytest.approx(np.finfo(np.float64).eps ** (1 / 3))
    json.dumps(result.to_dict(), allow_nan=False)


def test_closed_loop_jacobian_of_a_float32_policy_uses_a_larger_step(linear):
    k = np.array([[0.2, 0.5]], np.float32)
    result = closed_loop_jacobian(linear, lambda y: -k @ y.astype(np.float32), [0.0, 0.0])
    assert result.step == pytest.approx(np.finfo(np.float32).eps ** (1 / 3))
    np.testing.assert_allclose(result.jacobian, A_LIN - B_LIN @ k, atol=1e-5)


def test_closed_loop_jacobian_checks_the_policy_output(linear):
    with pytest.raises(ValueError, match="1 commands"):
        closed_loop_jacobian(linear, lambda y: np.zeros(2), [0.0, 0.0])
