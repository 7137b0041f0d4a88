"""Galerkin bases of the micromirror (jaxshape.mirror torsion_basis / bending_basis, dissertation (5.19)-(5.25))."""

import equinox as eqx
import numpy as np
import pytest
from scipy.optimize import brentq

from jaxshape.mirror import (
    MirrorParams,
    antisymmetric_characteristic, bending_basis, mass_weighted_gram, printed_characteristic,
    symmetric_characteristic, torsion_basis, torsion_indices,
)

M_R = float(MirrorParams.table_6_1().mass_ratio)  # ~49.6


@pytest.fixture(scope="module")
def basis_fn():
    # one compilation for every mass ratio (traced), six modes of both parities
    return eqx.filter_jit(lambda mr: bending_basis(mr, 6, symmetric_only=False))


def _cc_roots(n):
    """Clamped-clamped beam: roots of 1 - cos k cosh k (scipy, independent)."""
    f = lambda k: np.cos(k) - 1.0 / np.cosh(k)  # same roots, well scaled
    return np.array([brentq(f, (j + 1.0) * np.pi, (j + 1.6) * np.pi) for j in range(n)])


def test_zero_mass_limit_is_clamped_clamped(basis_fn):
    b = basis_fn(np.float64(0.0))
    np.testing.assert_allclose(np.asarray(b.k), _cc_roots(6), rtol=1e-12)
    # parities alternate symmetric / antisymmetric for the plain beam
    assert np.asarray(b.symmetric).tolist() == [True, False, True, False, True, False]


@pytest.mark.parametrize("m_r", [0.3, M_R])
def test_printed_determinant_equals_factored_form(m_r):
    # (5.23) as printed = 4 cosh^2(k/2) F_s F_a where both are accurate (k < ~20)
    k = np.linspace(0.3, 20.0, 157)
    c = k / 2
    printed = np.asarray(printed_characteristic(k, m_r))
    factored = 4 * np.cosh(c) ** 2 * np.asarray(symmetric_characteristic(c, m_r)) \
        * np.asarray(antisymmetric_characteristic(c))
    # the printed terms are O(m_r k cosh k cosh^2(k/2)) and cancel to O(cosh k): agreement
    # to rounding of the largest term is all that float64 allows
    scale = np.cosh(k) * np.cosh(k / 2) ** 2 * (1 + m_r * k)
    assert np.max(np.abs(printed - factored) / scale) < 1e-13
    small = k < 8
    np.testing.assert_allclose(printed[small], factored[small], rtol=1e-9, atol=1e-12)


def test_printed_roots_agree_with_factored_roots(basis_fn):
    b = basis_fn(np.float64(M_R))
    k = np.asarray(b.k)
    for ki in k[k < 18]:
        r = brentq(lambda x: float(printed_characteristic(x, M_R)), ki - 0.05, ki + 0.05,
                   xtol=1e-14)
        assert abs(r - ki) < 1e-9 * ki
    # the factored form stays accurate where the printed one has lost all digits
    kk = 60.0
    fs = float(symmetric_characteristic(kk / 2, M_R))
    assert abs(fs) < 1e4  # O(m_r k), while (5.23) is O(e^k) with cancelling terms


def test_mode_shapes_satisfy_5_21(basis_fn):
    b = basis_fn(np.float64(M_R))
    k = np.asarray(b.k)
    for xi in (0.0, 1.0):
        np.testing.assert_allclose(np.asarray(b.derivative(xi, 0)), 0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(b.derivative(xi, 1)) / k, 0, atol=1e-12)
    eps = 1e-9
    for order in (0, 1, 2):  # continuity of phi, phi', phi'' at the mass
        left = np.asarray(b.derivative(0.5 - eps, order)) / k**order
        right = np.asarray(b.derivative(0.5 + eps, order)) / k**order
        np.testing.assert_allclose(left, right, atol=1e-7)
    jump = (np.asarray(b.derivative(0.5 + eps, 3)) - np.asarray(b.derivative(0.5 - eps, 3)))
    np.testing.assert_allclose(jump / k**3, M_R * k * np.asarray(b.mid), atol=1e-6)


def test_mass_weighted_orthonormality(basis_fn):
    for m_r in (0.0, 2.0, M_R):
        b = basis_fn(np.float64(m_r))
        np.testing.assert_allclose(np.asarray(mass_weighted_gram(b)), np.eye(6), atol=1e-11)
        ups = np.asarray(b.upsilon_matrix)
        k4 = np.asarray(b.k) ** 4
        np.testing.assert_allclose(np.diag(ups), k4, rtol=1e-10)
        off = ups - np.diag(np.diag(ups))
        assert np.max(np.abs(off)) < 1e-10 * k4.max()
    # with the heavy plate the plain Gram matrix is far from the identity (erratum (5.24))
    b = basis_fn(np.float64(M_R))
    G = np.asarray(b.gram)
    assert abs(G[0, 0] - 1) > 0.5
    np.testing.assert_allclose(G, np.eye(6) - M_R * np.outer(b.mid, b.mid), atol=1e-11)


@pytest.mark.parametrize("n_modes", [3, 12, 30])
def test_quadrature_rule_resolves_the_basis(n_modes):
    # the half-beam Gauss rule shrinks with the basis (16 + 4 n nodes): the identities
    # <phi_i, phi_j>_m = delta_ij and int phi_i''^2 = k_i^4 (both exact, independent of
    # the quadrature) must still hold to rounding at the largest k of the basis
    for m_r in (0.0, M_R):
        b = bending_basis(np.float64(m_r), n_modes)
        np.testing.assert_allclose(np.asarray(mass_weighted_gram(b)), np.eye(n_modes),
                                   atol=1e-11)
        k4 = np.asarray(b.k) ** 4
        np.testing.assert_allclose(np.diag(np.asarray(b.upsilon_matrix)), k4, rtol=1e-10)


def test_heavy_plate_fundamental_is_the_lumped_spring(basis_fn):
    # k^4 -> 192/m_r (mass on two clamped-guided springs) as m_r -> infinity
    b = basis_fn(np.float64(1e6))
    assert abs(float(b.k[0]) ** 4 * 1e6 / 192 - 1) < 1e-4


def test_torsion_basis():
    t = torsion_basis(4)
    np.testing.assert_array_equal(np.asarray(t.index), [1, 3, 5, 7])
    np.testing.assert_allclose(np.asarray(t.Lambda), (np.array([1, 3, 5, 7]) * np.pi) ** 2)
    np.testing.assert_allclose(np.asarray(t.mid), np.sqrt(2) * np.array([1, -1, 1, -1]))
    xi = np.linspace(0, 1, 2001)
    psi = np.asarray(t(xi))
    gram = np.trapezoid(psi[:, :, None] * psi[:, None, :], xi, axis=0)
    np.testing.assert_allclose(gram, np.eye(4), atol=1e-5)
    assert torsion_indices(3, symmetric_only=False) == (1, 2, 3)


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_bad_mode_counts(bad):
    with pytest.raises(ValueError, match="n_torsion"):
        torsion_basis(bad)
    with pytest.raises(ValueError, match="n_bending"):
        bending_basis(1.0, bad)


def test_even_only_basis_rejected():
    with pytest.raises(ValueError, match="n_torsion.*even-only"):
        torsion_basis((2, 4, 6))
    assert torsion_indices((1, 2)) == (1, 2)
    with pytest.raises(ValueError, match="mass_ratio"):
        bending_basis(-1.0, 2)
