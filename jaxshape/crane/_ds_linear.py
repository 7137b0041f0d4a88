"""The linear variable-length pendulum (3.21)-(3.22) of the double-step shaper: its
frequencies, damping and phase integrals and the stage constraint residuals ((3.36),
(3.45)-(3.47)), shared by the double-step solve (`_ds_solve`), its global search
(`_ds_search`) and the exact double step (`_exact_ds`)."""


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ._params import CraneParams, check_cable_length
from ._limits import HoistPlan, _arrays, _f

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


# ============================================================== linear plant (3.22)
def _alpha(params):
    return (params.trolley_spacing - params.spreader_spacing) / params.spreader_spacing


def _hanging(params, L, Ld, Ldd):
    """l = k_3(L) = sqrt(L^2 - (d-w)^2/4) and its first two time derivatives."""
    c = 0.25 * (params.trolley_spacing - params.spreader_spacing) ** 2
    l = jnp.sqrt(L**2 - c)
    ld = L * Ld / l
    ldd = (Ld**2 + L * Ldd) / l - (L * Ld) ** 2 / l**3
    return l, ld, ldd


def _denominator(params, l):
    """L^2 - 2 alpha R L + alpha^2 (kbar^2 + R^2) of (3.22), at l [m^2]."""
    a, R, kb = _alpha(params), params.cg_offset, params.radius_of_gyration
    return l**2 - 2 * a * R * l + a**2 * (kb**2 + R**2)


def linear_frequency(params: CraneParams, L: ArrayLike, Ldot: ArrayLike = 0.0,
                     Lddot: ArrayLike = 0.0) -> Array:
    """omega_o(t) of (3.22) [rad/s] at cable length L [m] (evaluated at l = k_3(L)):

        omega_o^2 = [g (l + alpha^2 R) - alpha (d R / w) l''] / [l^2 - 2 alpha R l
                     + alpha^2 (kbar^2 + R^2)],   alpha = (d - w) / w.
    """
    check_cable_length(params, L, "linear_frequency: L (the cable length)")
    l, _, ldd = _hanging(params, _f(L), _f(Ldot), _f(Lddot))
    a, R, d, w = _alpha(params), params.cg_offset, params.trolley_spacing, params.spreader_spacing
    num = params.gravity * (l + a**2 * R) - a * d * R * ldd / w
    return jnp.sqrt(num / _denominator(params, l))


def hoist_damping(params: CraneParams, L: ArrayLike, Ldot: ArrayLike) -> Array:
    """mu(t) of (3.22) [1/s]: mu = l' (l - alpha R) / [l^2 - 2 alpha R l + alpha^2 (kbar^2+R^2)].

    Positive when lowering (Ldot > 0): the sway decays; negative when hoisting.
    """
    check_cable_length(params, L, "hoist_damping: L (the cable length)")
    l, ld, _ = _hanging(params, _f(L), _f(Ldot), 0.0)
    return ld * (l - _alpha(params) * params.cg_offset) / _denominator(params, l)


def damping_integral(params: CraneParams, hoist: HoistPlan, t1: ArrayLike, t2: ArrayLike):
    """int_{t1}^{t2} mu dt, in closed form: mu = d/dt [ln D(l)] / 2 with D the denominator
    of (3.22), so the integral is ln(D(l(t2)) / D(l(t1))) / 2 (exact, no quadrature)."""
    l1 = _hanging(params, hoist.kinematics(t1)[0], 0.0, 0.0)[0]
    l2 = _hanging(params, hoist.kinematics(t2)[0], 0.0, 0.0)[0]
    return 0.5 * jnp.log(_denominator(params, l2) / _denominator(params, l1))


def phase_integral(params: CraneParams, hoist: HoistPlan, t1: ArrayLike, t2: ArrayLike,
                   frequency=None):
    """int_{t1}^{t2} omega(t) dt [rad] ((3.41)-(3.44)), by Gauss-Legendre quadrature (8
    nodes) on every smooth piece of the hoist plan between t1 and t2: Lddot, hence omega,
    jumps at the hoist's switching times, so the interval is split there (the split points
    are clipped into [t1, t2], which keeps the integral smooth in t1, t2 and the hoist times).
    t1, t2 may be arrays of the same shape (one integral each).

    ``frequency(params, L, Ldot, Lddot)`` defaults to `linear_frequency` (3.22).
    """
    freq = linear_frequency if frequency is None else frequency
    t1, t2 = _f(t1), _f(t2)
    shape = jnp.shape(t1)
    t1, t2 = jnp.ravel(t1), jnp.ravel(t2)
    bp = jnp.sort(hoist.breakpoints)
    edges = jnp.concatenate([t1[:, None], jnp.clip(bp[None, :], t1[:, None], t2[:, None]),
                             t2[:, None]], axis=1)
    a, b = edges[:, :-1], edges[:, 1:]
    half, mid = 0.5 * (b - a), 0.5 * (b + a)
    nodes = mid[..., None] + half[..., None] * _GL_X
    refs = jnp.broadcast_to(mid[..., None], nodes.shape)

    def omega_at(t, ref):
        L, Ld, Ldd = hoist.kinematics(t, ref)
        return freq(params, L, Ld, Ldd)

    om = jax.vmap(omega_at)(nodes.ravel(), refs.ravel()).reshape(nodes.shape)
    return jnp.sum(half * (om @ _GL_W), axis=-1).reshape(shape)


def _coefficients(params, L):
    """(omega_o, c_1..c_4) of (2.15) at cable length L, by `_coefficients_autodiff`.

    `crane.frequency.frequency_coefficients` (issue 6) computes the same quantities by
    nested forward-mode autodiff; inside the shapers' jitted solves that compiled for ~40 s
    on the CI machine, so the shapers use the Chebyshev-interpolation form below. (During
    development it agreed with nested third-order autodiff of the same E to ~1e-10; the
    tests check omega_o and c_4 against the printed closed forms, exact for k1 = 1.)
    Jitted: called eagerly (SingleStep's coast-cycle choice, `periods`) its ~200 small ops
    took ~20 s of op-by-op dispatch and compilation.
    """
    return _coefficients_jit(_arrays(params), _f(L))


_CHEB_N = 12
_CHEB_H = 0.05
_CHEB_X = _CHEB_H * np.cos(np.pi * (np.arange(_CHEB_N) + 0.5) / _CHEB_N)
_CHEB_VINV = np.linalg.inv(np.vander(_CHEB_X / _CHEB_H, _CHEB_N, increasing=True))


@eqx.filter_jit
def _coefficients_jit(params, L):
    return _coefficients_autodiff(params, L)


def _coefficients_autodiff(params, L):
    """omega_o, c_1..c_4 of (2.15) from the exact double-pendulum Euler-Lagrange equation
    E = m(phi) phiddot + k(phi) + F(phi) fddot (at phidot = 0; E of `DoublePendulum`, fixed
    L): omega_o^2 = k'(0)/m(0), c_4 = k_3 F(0)/m(0), c_1 = m''(0)/(2 m(0)),
    c_3 = -k'''(0)/(6 m(0)), c_2 = -k_3 F''(0)/(2 m(0)) (normalised so that the phiddot
    coefficient is 1, xi = fddot/k_3, as in (2.15); the phi phidot^2 coefficient equals c_1
    by the Lagrangian structure).

    The Taylor coefficients of m, k, F come from interpolation at 12 Chebyshev points in
    |phi| <= 0.05 rad (E is analytic with a radius of about arcsin(w/d) = 0.5 rad, so the
    interpolant's coefficients are exact to about 1e-12): 36 evaluations of E, where nested
    third-order autodiff of E took about a minute to compile.
    """
    from ._pendulums import DoublePendulum

    L = _f(L)
    k3 = params.vertical_cable_projection(L)

    def E(phi, phidd, f):
        return DoublePendulum.euler_lagrange_residual(phi, 0.0 * phi, phidd, f, L, 0.0 * L,
                                                      0.0 * L, params)

    x = jnp.asarray(_CHEB_X)
    k = jax.vmap(lambda p: E(p, 0.0 * p, 0.0 * p))(x)
    m = jax.vmap(lambda p: E(p, 1.0 + 0.0 * p, 0.0 * p))(x) - k
    F = jax.vmap(lambda p: E(p, 0.0 * p, 1.0 + 0.0 * p))(x) - k
    scale = _CHEB_H ** jnp.arange(_CHEB_N)
    ck, cm, cF = (jnp.asarray(_CHEB_VINV) @ v / scale for v in (k, m, F))
    m0 = cm[0]
    return (jnp.sqrt(ck[1] / m0), cm[2] / m0, -k3 * cF[2] / m0, -ck[3] / m0, k3 * cF[0] / m0)


# ============================================================== double step (3.21)-(3.47)
def _wkb_log_ratio(params, hoist, t1, t2):
    """ln(omega(t2)/omega(t1)) / 2: the q^(-1/4) factor of the WKB amplitude (3.29)-(3.30)
    (q ~ omega_o^2), which the dissertation drops ("we only use the fact that the amplitude
    of the response is exponentially damped")."""
    w1 = linear_frequency(params, *hoist.kinematics(t1))
    w2 = linear_frequency(params, *hoist.kinematics(t2))
    return 0.5 * jnp.log(w2 / w1)


def double_step_residual(z, params, hoist, start, acc, vel, *, printed_signs=False,
                         frequency=None, wkb=False):
    """The four constraint equations of one DS stage starting at `start` [s], in the form
    that is solved: the phase-plane geometry of Fig. 3.11 written with complex numbers.

    z = (t_a1, t_o, t_c1, t_a2) relative to `start`. In the plane phi + i phidot/omega a
    step of phase angle a about the centre c with amplitude factor e^{-M} maps z to
    c + (z - c) e^{-M} e^{-i a} (clockwise; amplitude factor exp(-int mu dt) of (3.26)).
    With b = 1 (the geometry is homogeneous in b), e_1 = exp(-int_0^{t_a1} mu),
    e_2 = exp(+int_{t_c1}^{t_a2} mu), M_c = int_{t_a1}^{t_c1} mu, A = 1 - e_1 e^{-i a_1}
    (end of the first step), C = 1 - e_2 e^{+i a_2} (start of the second step, which must
    end at the origin):

        r_1 = e_1 sin(a_1 + b_1) - sin b_1         (A e^{-i b_1} is real: t_o is on phidot = 0)
        r_2 = e_2 sin(a_2 + b_2) - sin b_2         (C e^{+i b_2} is real)
        r_3 = e^{-M_c} Re(A e^{-i b_1}) - Re(C e^{i b_2})   (the coast path p_c joins A, C)
        r_4 = (a (t_a1 + t_a2 - t_c1) - v) / v     (3.36)

    r_1 is the law of sines of triangle OAB combined with the law of cosines, i.e. (3.45)
    ((3.37)-(3.38)) without the squaring that adds the spurious branch sin b_1 = 0; r_2 is
    (3.46), r_3 is (3.47) (equal coast amplitudes, on the same side of the axis). The
    printed (3.45)-(3.47), with the seed's errata applied, are `double_step_constraints`;
    the tests check that this system's root satisfies them.
    ``printed_signs=True`` flips the exponent signs back to the printed (3.31)-(3.35).
    ``wkb=True`` (beyond the text) adds the q^(-1/4) factor of the WKB amplitude.
    """
    ta1, to, tc1, ta2 = z[0], z[1], z[2], z[3]
    s = start
    # printed_signs / wkb may be bools or 0/1 arrays (traced flags: one compilation of the
    # DS solve serves every variant)
    sg = 1.0 - 2.0 * jnp.asarray(printed_signs, dtype=float)
    M1 = sg * damping_integral(params, hoist, s, s + ta1)
    M2 = sg * damping_integral(params, hoist, s + tc1, s + ta2)
    Mc = sg * damping_integral(params, hoist, s + ta1, s + tc1)
    if not (isinstance(wkb, bool) and not wkb):
        kw = jnp.asarray(wkb, dtype=float)
        M1 = M1 + kw * _wkb_log_ratio(params, hoist, s, s + ta1)
        M2 = M2 + kw * _wkb_log_ratio(params, hoist, s + tc1, s + ta2)
        Mc = Mc + kw * _wkb_log_ratio(params, hoist, s + ta1, s + tc1)
    a1, b1, b2, a2 = _phases(params, hoist, s, z, frequency)
    e1, e2 = jnp.exp(-M1), jnp.exp(M2)
    r1 = e1 * jnp.sin(a1 + b1) - jnp.sin(b1)
    r2 = e2 * jnp.sin(a2 + b2) - jnp.sin(b2)
    r3 = (jnp.exp(-Mc) * (jnp.cos(b1) - e1 * jnp.cos(a1 + b1))
          - (jnp.cos(b2) - e2 * jnp.cos(a2 + b2)))
    r4 = (acc * (ta1 + ta2 - tc1) - vel) / vel
    return jnp.stack([r1, r2, r3, r4])


def double_step_constraints(z, params, hoist, start, acc, vel, *, frequency=None):
    """The printed constraint equations (3.45), (3.46), (3.47), (3.36) with the seed's
    errata applied (residual form: left minus right side), for checking a solution:

        (3.45) e^{-2M1} sin^2 a1 / sin^2 b1 - (1 + e^{-2M1} - 2 e^{-M1} cos a1)
               [printed: exponent +2M1 (sign erratum (3.31)-(3.35)) and 2 e^{2M} cos a1,
               which reads 2 e^{M} cos a1]
        (3.46) e^{+2M2} sin^2 a2 / sin^2 b2 - (1 + e^{+2M2} - 2 e^{+M2} cos a2)
               [printed bounds t_c1..t_a1 read t_c1..t_a2; sign erratum]
        (3.47) e^{+M} sin a2 / sin b2 - sin a1 / sin b1, M = int_0^{t_a2} mu
               [printed exponent over 0..t_a1: it integrates over the whole stage]
        (3.36) a (t_a1 + t_a2 - t_c1) - v
    """
    ta1, to, tc1, ta2 = z[0], z[1], z[2], z[3]
    s = start
    M1 = damping_integral(params, hoist, s, s + ta1)
    M2 = damping_integral(params, hoist, s + tc1, s + ta2)
    M = damping_integral(params, hoist, s, s + ta2)
    a1, b1, b2, a2 = _phases(params, hoist, s, z, frequency)
    sin, cos, exp = jnp.sin, jnp.cos, jnp.exp
    r45 = exp(-2 * M1) * sin(a1) ** 2 / sin(b1) ** 2 - (1 + exp(-2 * M1) - 2 * exp(-M1) * cos(a1))
    r46 = exp(2 * M2) * sin(a2) ** 2 / sin(b2) ** 2 - (1 + exp(2 * M2) - 2 * exp(M2) * cos(a2))
    r47 = exp(M) * sin(a2) / sin(b2) - sin(a1) / sin(b1)
    r36 = acc * (ta1 + ta2 - tc1) - vel
    return jnp.stack([r45, r46, r47, r36])


def _phases(params, hoist, s, z, frequency):
    """(alpha_1, beta_1, beta_2, alpha_2) of (3.41)-(3.44) in one quadrature call."""
    ta1, to, tc1, ta2 = z[0], z[1], z[2], z[3]
    lo = s + jnp.stack([0.0 * ta1, ta1, to, tc1])
    hi = s + jnp.stack([ta1, to, tc1, ta2])
    if frequency is None or callable(frequency):
        fa = fc = frequency
    else:
        fa, fc = frequency
    if fa is fc:
        return phase_integral(params, hoist, lo, hi, fa)
    pa = phase_integral(params, hoist, lo[jnp.array([0, 3])], hi[jnp.array([0, 3])], fa)
    pc = phase_integral(params, hoist, lo[1:3], hi[1:3], fc)
    return pa[0], pc[0], pc[1], pa[1]


def _stage_guess(params, hoist, t, acc, vel, branch=0):
    """Fixed-length closed form at the cable length at time t: t_a1 = v / (2a),
    alpha = omega t_a1, beta = (pi/2 - alpha/2) mod pi (isosceles triangle of Fig. 3.11);
    ``branch`` k adds k pi to beta (k more coast periods: the same fixed-length root family)."""
    L, Ld, Ldd = hoist.kinematics(t)
    w = linear_frequency(params, L, 0.0, 0.0)
    ta1 = vel / (2 * acc)
    alpha = w * ta1
    beta = jnp.mod(0.5 * jnp.pi - 0.5 * alpha, jnp.pi) + branch * jnp.pi
    to = ta1 + beta / w
    tc1 = to + beta / w
    return jnp.stack([ta1, to, tc1, tc1 + ta1])


def _stage_distance(z, acc, vel0, sign):
    """Distance covered during one stage (accel: sign=+1 from v=0; decel: sign=-1 from v)."""
    ta1, _, tc1, ta2 = z[0], z[1], z[2], z[3]
    return vel0 * ta2 + sign * acc * (0.5 * ta2**2 - 0.5 * (ta2 - ta1) ** 2
                                      + 0.5 * (ta2 - tc1) ** 2)


