"""The closed form in double precision (scipy.special), checked point by point.

The same solution as blade_osc.closed_form, term for term, about 100-1000 times
faster than mpmath, with mpmath (ClosedFormSolution) wherever the per-point
error estimate cannot certify FAST_RTOL. Use it through
closed_form(params, t, method='auto'), or closed_form_fast() for the estimate.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from .closed_form import ClosedFormSolution
from .params import RigParams

# =====================================================================================
# Fast path: the same closed form in double precision (scipy.special), checked point by
# point, with mpmath (ClosedFormSolution) wherever the check cannot certify FAST_RTOL.
# =====================================================================================
#
# What is evaluated is the closed form above, term for term: the even/odd Kummer pair
# (scipy.special.hyp1f1, which is Boost's 1F1), the variation-of-constants integrals J1,
# J2 (Gauss-Legendre on pieces of a few local time scales, accumulated over the sorted
# output times), and the elementary constant-omega segment (stable exp/expm1/exprel
# forms, so critical and near-critical damping need no special case).
#
# * hyp1f1 costs 2-20 us a call where a = -nu/2 < -1 and tau^2 is not far beyond the
#   turning point, so it is called only at anchors, the centres of cells that tile the
#   range of s = |tau| (each a bounded local phase wide). Inside a cell the same two
#   functions are summed from their Taylor series about the anchor, whose coefficients the
#   Weber equation y'' = (s^2 - lam) y gives exactly: no time stepping, every point is
#   expanded from its own cell's anchor, and a majorant series bounds the truncation.
# * Accuracy a posteriori, not from a table: inside a cell the two computed functions are
#   exact solutions through slightly wrong anchor data, i.e. an exact basis whose
#   Wronskian is off by the computed defect |W - 1| (W = 1 exactly). Such a basis gives
#   the right propagator up to that defect; what hyp1f1's errors can spoil is only the
#   mismatch between neighbouring cells. Both neighbours' expansions are evaluated at
#   their common edge, applied to the solution's actual coefficients (homogeneous and the
#   forcing integral up to that edge), and the mismatch, an error solution from that edge
#   on, is carried to every later output time: with the computed basis where it is well
#   conditioned at the edge (the oscillatory region), else with a Gronwall bound of the
#   Weber equation (energy norm y^2 + (y'/k)^2). So the estimate follows the solution,
#   not the basis: the even/odd pair cancels where the solution is recessive at large
#   |tau|, and exactly there the mismatches come out large and the points fall back (so
#   do the points behind such a region: double precision cannot resolve the check
#   through it).
# * Parabolic cylinder functions: scipy's pbvv (V) loses up to all digits inside the
#   oscillatory region (nu >~ 5), pbdv up to all digits at negative arguments (D_nu(-x),
#   the paper's second solution) and ~1e-8 near x = 5.8 for nu < 0 (recurrences in the
#   order); pbdv is never called here with a negative argument (the equation is even in
#   tau, so s = |tau| is used). U, V are a numerically satisfactory pair far beyond the
#   turning point, and are used only there, point by point: a second chance for
#   unforced points the Kummer pair cannot certify, in the region where a survey against
#   mpmath found them accurate (their error bound is that survey's, with a 5x margin).
# * The estimate is relative to the state size max(|x|, |x'|/rate), as in
#   ClosedFormSolution, and adds rounding (a few eps of the magnitude of every sum), the
#   Taylor truncation, the quadrature, and the effect of the parameters' rounding (eps
#   times the accumulated phase). A point goes to mpmath when the estimate exceeds rtol,
#   leaves the domain below, or is not finite. It is a first-order estimate, not a proof;
#   test/test_closed_form_fast.py checks the outcome against mpmath.

FAST_RTOL = 1e-10
_EPS = 2.220446049250313e-16

# Domain of the fast Kummer path: hyp1f1 was surveyed against mpmath for nu in
# [-40, 250], s^2 <= 600 (error <= 7e-13 of the larger envelope of the pair); beyond
# s^2 ~ 700, e^{s^2} overflows.
_KUMMER_NU = (-40.0, 250.0)
_KUMMER_ZMAX = 600.0
# pbdv/pbvv: <= 2e-13 of each function's envelope for 0 <= nu <= 80 and
# s >= max(7.5, sqrt(1.8 lam + 40)) (grid survey up to s = 30); 5x margin, s <= 24.
_WEBER_NU = (0.0, 80.0)
_WEBER_SMAX = 24.0
_WEBER_ACCURACY = 1e-12
_WEBER_WRONSKIAN = 2.0 / math.sqrt(math.pi)  # W_s[U(a, sqrt2 s), V(a, sqrt2 s)]
# Taylor continuation inside a cell: degree and reach (local scale x half-width). Each
# cell costs four hyp1f1 anchors, the largest single cost of a call; at reach 3 the
# degree-28 majorant's tail stays below 1e-14 of the sum (the cells' trust test) on the
# scenarios and the bench's hard cases, with 2 of transient I's 8 cells fewer than at
# 2.5, and no more points uncertified (a random survey of 40 rigs: the same fraction).
_TAYLOR_DEGREE = 28
_TAYLOR_REACH = 3.0
_POWERS = np.arange(64, dtype=float)
_UNIT_GRID = np.linspace(0.0, 1.0, 129)
_SUMS = {m: np.stack([np.ones(m + 1), np.arange(m + 1.0)], axis=1) for m in range(8, 48)}
# Gauss-Legendre for the forcing integrals: nodes per piece, piece length x local rate,
# and the error allowed for (of the integral of |integrand|; the Bernstein-ellipse bound
# for these entire integrands is ~1e-20).
_GL_NODES = 10
_GL_REACH = 1.5
_GL_ACCURACY = 1e-15


@functools.cache
def _special():
    # scipy.special is imported on first use, so the mpmath path pays nothing for it (the
    # module is kept: an import statement costs as much as a small ufunc call).
    from scipy import special
    return special


def _q(x):
    return x.as_integer_ratio()


def _q_sub(a, b):
    return a[0] * b[1] - b[0] * a[1], a[1] * b[1]


def _q_mul(a, b):
    return a[0] * b[0], a[1] * b[1]


def _q_div(a, b):
    return a[0] * b[1], a[1] * b[0]


class _FastParams:
    """Derived quantities in double. nu, K and Omega^2 (which cancel) are formed exactly
    from the RigParams floats with integers and rounded once (int / int is correctly
    rounded), so they are as close to mpmath's as a double gets."""

    def __init__(self, p: RigParams):
        self.A = p.damping / p.mass
        self.k2m = p.k2 / p.mass
        self.alpha = -p.brake_torque / p.shaft_inertia
        self.f = p.axial_force / p.mass
        self.omega0, self.x0, self.v0 = p.omega0, p.x0, p.v0
        self.rate = math.sqrt(self.k2m + p.omega0 ** 2 + abs(self.alpha) + self.A ** 2) or 1.0
        mass, k2, damping = _q(p.mass), _q(p.k2), _q(p.damping)
        A = _q_div(damping, mass)
        quarter_A2 = _q_div(_q_mul(A, A), (4, 1))
        k2m = _q_div(k2, mass)
        self.t_stop = None
        if self.alpha != 0:
            kappa = _q_sub(k2m, quarter_A2)
            self.kappa = kappa[0] / kappa[1]
            two_alpha = _q_div(_q_mul((2, 1), _q(abs(p.brake_torque))), _q(p.shaft_inertia))
            nu = _q_sub(_q_div(kappa, two_alpha), (1, 2))
            self.nu = nu[0] / nu[1]
            self.r = math.sqrt(abs(self.alpha))
            if p.brake_torque > 0 and p.omega0 > 0:
                stop = _q_div(_q_mul(_q(p.omega0), _q(p.shaft_inertia)), _q(p.brake_torque))
                self.t_stop = stop[0] / stop[1]
        # Constant-omega segment: omega0 throughout (alpha = 0, or braked at rest), or 0
        # after a stop. K = k2/m - omega^2, Omega^2 = K - A^2/4.
        omega_c = _q(p.omega0) if self.alpha == 0 else (0, 1)
        K = _q_sub(k2m, _q_mul(omega_c, omega_c))
        omega_sq = _q_sub(K, quarter_A2)
        self.K, self.omega_sq = K[0] / K[1], omega_sq[0] / omega_sq[1]
        self.constant_only = self.alpha == 0 or (p.brake_torque > 0 and p.omega0 == 0)


# -- the even/odd Kummer pair, as functions of s = |tau| >= 0 (s-derivatives, W = 1) -----
_KUMMER_B = np.array([[0.5], [1.5], [1.5], [2.5]])   # b of the four 1F1 in _kummer_direct


def _kummer_direct(nu, s):
    """y1, y1', y2, y2' at s by scipy.special.hyp1f1."""
    z = s * s
    gauss = np.exp(-z / 2)
    # M(-nu/2, 1/2, z), M((1 - nu)/2, 3/2, z) and both with a, b one higher: one call.
    m1, m2, m1_next, m2_next = _special().hyp1f1(
        np.array([[-nu / 2], [(1 - nu) / 2], [1 - nu / 2], [(3 - nu) / 2]]), _KUMMER_B, z)
    s_gauss = s * gauss
    out = np.empty((4,) + np.shape(s))
    out[0] = gauss * m1
    out[1] = s_gauss * (-2 * nu * m1_next - m1)
    out[2] = s_gauss * m2
    out[3] = gauss * ((1 - z) * m2 + 2 * (1 - nu) / 3 * z * m2_next)
    return out


def _scale(s, lam):
    """Local wavenumber (or growth rate) k of y'' = (s^2 - lam) y, floored at 1."""
    return np.sqrt(np.abs(s * s - lam) + 1)


_TAYLOR_TABLES = {}


def _taylor_polynomials(q0, q1):
    """alpha_k(q0, q1), beta_k(q0, q1), k = 0 .. degree + 1 (array (cells, 2, degree + 2)):
    the Taylor coefficients about s_a of the solutions of y'' = (q0 + q1 h + h^2) y with
    (y, y') = (1, 0) and (0, 1) at h = 0. The polynomials' rational coefficients are
    built once from the recurrence (k + 2)(k + 1) c_{k+2} = q0 c_k + q1 c_{k-1} + c_{k-2}."""
    m = _TAYLOR_DEGREE
    table = _TAYLOR_TABLES.get(m)
    if table is None:
        def series(c0, c1):
            c = [c0, c1]
            for k in range(m):
                new = {}
                for shift, source in (((1, 0), k), ((0, 1), k - 1), ((0, 0), k - 2)):
                    if source >= 0:
                        for (i, j), value in c[source].items():
                            key = (i + shift[0], j + shift[1])
                            new[key] = new.get(key, 0) + value
                c.append({key: value / ((k + 2) * (k + 1)) for key, value in new.items()})
            return c
        one = Fraction(1)
        a, b = series({(0, 0): one}, {}), series({}, {(0, 0): one})
        # One row per monomial q0^i q1^j that occurs (85 of the 15 x 10 at degree 28).
        monomials = sorted({key for c in a + b for key in c})
        row_of = {key: row for row, key in enumerate(monomials)}
        rows = np.zeros((len(monomials), 2 * (m + 2)))
        for part, series_ in enumerate((a, b)):
            for k, c in enumerate(series_):
                for key, value in c.items():
                    rows[row_of[key], part * (m + 2) + k] = float(value)
        exponents = np.array(monomials).T
        table = _TAYLOR_TABLES[m] = (rows, exponents[0], exponents[1], exponents.max() + 1)
    rows, i_of, j_of, width = table
    n = q0.size
    powers = np.empty((2, n, width))
    powers[:, :, 0] = 1.0
    powers[0, :, 1:] = q0[:, None]
    powers[1, :, 1:] = q1[:, None]
    np.cumprod(powers, axis=2, out=powers)
    mono = powers[0].take(i_of, axis=1) * powers[1].take(j_of, axis=1)
    return (mono @ rows).reshape(n, 2, m + 2)


class _KummerCells:
    """Cells tiling [s_lo, s_hi], hyp1f1 at their centres, Taylor series inside."""

    def __init__(self, nu, s_lo, s_hi):
        self.nu = nu
        self.lam = lam = 2 * nu + 1
        m = _TAYLOR_DEGREE
        grid = s_lo + (s_hi - s_lo) * _UNIT_GRID
        self.grid = grid
        kap = np.sqrt(np.abs(grid * grid - lam) + 2 * grid + 1) + 1
        phase = (np.maximum(kap[1:], kap[:-1]) * (grid[1] - grid[0])).cumsum()
        cells = max(1, int(math.ceil(phase[-1] / (2 * _TAYLOR_REACH))))
        bounds = np.empty(cells + 1)
        bounds[0], bounds[-1] = s_lo, s_hi
        bounds[1:-1] = np.interp(np.arange(1, cells) * (phase[-1] / cells), phase, grid[1:])
        self.edges = bounds[1:-1]
        centers = (bounds[:-1] + bounds[1:]) / 2
        radius = (bounds[1:] - bounds[:-1]) / 2

        u0 = _kummer_direct(nu, centers)
        q0 = centers * centers - lam
        abs_q0 = np.abs(q0)
        k_a = np.sqrt(abs_q0 + 1)
        # c_k = y(s_a) alpha_k + y'(s_a) beta_k, alpha_k and beta_k polynomials in
        # (q0, q1 = 2 s_a) with positive coefficients; with |q0| and start (1, k_a)
        # they give the majorant series.
        q1 = centers * 2
        ab = _taylor_polynomials(np.concatenate((q0, abs_q0)), np.concatenate((q1, q1)))
        coef = u0.T.reshape(cells, 2, 2) @ ab[:cells]   # (cells, function, k)
        major = ((ab[cells:, 0] + k_a[:, None] * ab[cells:, 1])
                 * radius[:, None] ** _POWERS[:m + 2])
        G, Gp = (major[:, :m + 1] @ _SUMS[m]).T
        positive = radius > 0
        inv_r = 1 / np.where(positive, radius, np.inf)
        Gp = np.where(positive, Gp * inv_r, k_a)
        tail = 2 * major[:, m + 1]
        tail_p = (m + 1) * tail * inv_r
        env = np.maximum(np.hypot(u0[0], u0[1] / k_a), np.hypot(u0[2], u0[3] / k_a))
        trusted = ((bounds[1:] ** 2 <= _KUMMER_ZMAX) & np.isfinite(env) & np.isfinite(G)
                   & (tail <= 1e-14 * G))
        if not _KUMMER_NU[0] <= nu <= _KUMMER_NU[1]:
            trusted[:] = False
        y1_y2p, y1p_y2 = u0[0] * u0[3], u0[1] * u0[2]
        w_terms = np.abs(y1_y2p) + np.abs(y1p_y2)
        defect = np.abs(y1_y2p - y1p_y2 - 1) + 4 * _EPS * w_terms
        if not trusted.all():   # no bounds (inf) in the cells not trusted
            env[~trusted] = np.inf
            defect[~trusted] = np.inf
        self.defect = defect
        # Truncation, and rounding of the sum and of the coefficients (an estimate:
        # 4 eps of the sum of |terms|, which the majorant bounds). Rows: value, derivative.
        self.errs = errs = np.empty((2, cells))
        np.multiply(env, 4 * _EPS * G + tail, out=errs[0])
        np.multiply(env, 4 * _EPS * Gp + tail_p, out=errs[1])
        self.centers = centers
        # Row k: the coefficients of h^k; columns y1, y1', y2, y2' of cell 0, then of cell
        # 1, ... (the derivative series shifted down by one).
        table = np.zeros((m + 1, cells, 4))
        table[:, :, 0::2] = coef[:, :, :m + 1].transpose(2, 0, 1)
        table[:m, :, 1::2] = (coef[:, :, 1:m + 1] * _POWERS[1:m + 1]).transpose(2, 0, 1)
        self.table = table.reshape(m + 1, cells * 4)
        self._B = None

    def cell_of(self, s):
        return self.edges.searchsorted(s, side='right')

    def gronwall(self, s):
        """B(s) with exp(|B(s) - B(e)|/2) bounding the growth of the energy norm
        (y^2 + (y'/k)^2)^(1/2) between e and s: |E'| <= beta E for E = y^2 + (y'/k)^2."""
        if self._B is None:
            grid, lam = self.grid, self.lam
            q = grid * grid - lam
            k = np.sqrt(np.abs(q) + 1)
            beta = np.where(q < 0, 1 / k, k * (2 * q + 1) / (q + 1)) + 2 * grid / (k * k)
            # Per grid step the larger end value, or the peak 1 + 2s where q changes sign.
            step = np.maximum(beta[1:], beta[:-1])
            step = np.where(q[1:] * q[:-1] <= 0, np.maximum(step, 1 + 2 * grid[1:]), step)
            self._B = 1.01 * np.concatenate(([0.0], np.cumsum(step * (grid[1] - grid[0]))))
        return np.interp(s, self.grid, self._B)

    def evaluate(self, s, owner):
        """u (4, n) = y1, y1', y2, y2' at s from the cells `owner`; e (2, n) the value and
        derivative error bounds of the series."""
        m = _TAYLOR_DEGREE
        n = s.size
        h = s - self.centers.take(owner)
        # h^k by doubling (h^(k+j) = h^j h^k for the rows filled so far): five products
        # instead of 27, with the same k - 1 roundings in each h^k as running products.
        powers = np.empty((m + 1, n))
        powers[0] = 1.0
        powers[1] = h
        k = 1
        while k < m:
            step = min(k, m - k)
            np.multiply(powers[1:step + 1], powers[k], out=powers[k + 1:k + 1 + step])
            k += step
        # Every point's series in every cell's coefficients (one small matmul is cheaper
        # than gathering each point's own cell's table), then each point's own cell.
        cells = self.centers.size
        every = (powers.T @ self.table).reshape(n * cells, 4)
        u = every.take(np.arange(n) * cells + owner, axis=0).T
        return u, self.errs.take(owner, axis=1)


def _weber_uv(nu, s):
    """U(a, sqrt2 s), V(a, sqrt2 s) (a = -nu - 1/2) and s-derivatives by pbdv/pbvv, with
    per-function error bounds (inf outside the surveyed domain). W_s = 2/sqrt(pi)."""
    special = _special()
    lam = 2 * nu + 1
    with np.errstate(all='ignore'):
        xi = math.sqrt(2) * s
        d, dp = special.pbdv(nu, xi)
        v, vp = special.pbvv(nu, xi)
        u = np.stack([d, math.sqrt(2) * dp, v, math.sqrt(2) * vp])
        k = _scale(s, lam)
        env1, env2 = np.hypot(u[0], u[1] / k), np.hypot(u[2], u[3] / k)
        inside = ((_WEBER_NU[0] <= nu <= _WEBER_NU[1])
                  & (s >= _weber_s_min(nu)) & (s <= _WEBER_SMAX)
                  & np.all(np.isfinite(u), axis=0))
        acc = np.where(inside, _WEBER_ACCURACY, np.inf)
        errs = np.stack([acc * env1, acc * k * env1, acc * env2, acc * k * env2])
    return u, errs


def _weber_s_min(nu):
    return max(7.5, math.sqrt(max(1.8 * (2 * nu + 1) + 40, 0.0)))


def _propagate(u, e, u0, e0, W, Y0, Y0p):
    """y(s), y'(s) from (Y0, Y0') at s0 in the basis u (4, n) with errors e (4, n); u0,
    e0 the basis and its errors at s0. Returns Y, Y', their first-order error bounds
    (with rounding), and the magnitude of the terms."""
    u1, u1p, u2, u2p = u
    e1, e1p, e2, e2p = e
    a1, a1p, a2, a2p = u0
    f1, f1p, f2, f2p = e0
    Y = (Y0 * (u1 * a2p - u2 * a1p) + Y0p * (u2 * a1 - u1 * a2)) / W
    Yp = (Y0 * (u1p * a2p - u2p * a1p) + Y0p * (u2p * a1 - u1p * a2)) / W
    X0, X0p, aW = abs(Y0), abs(Y0p), abs(W)
    mag = (X0 * (np.abs(u1 * a2p) + np.abs(u2 * a1p))
           + X0p * (np.abs(u2 * a1) + np.abs(u1 * a2))) / aW
    mag_p = (X0 * (np.abs(u1p * a2p) + np.abs(u2p * a1p))
             + X0p * (np.abs(u2p * a1) + np.abs(u1p * a2))) / aW
    err = (X0 * (e1 * abs(a2p) + np.abs(u1) * f2p + e2 * abs(a1p) + np.abs(u2) * f1p)
           + X0p * (e2 * abs(a1) + np.abs(u2) * f1 + e1 * abs(a2) + np.abs(u1) * f2)) / aW
    err_p = (X0 * (e1p * abs(a2p) + np.abs(u1p) * f2p + e2p * abs(a1p) + np.abs(u2p) * f1p)
             + X0p * (e2p * abs(a1) + np.abs(u2p) * f1 + e1p * abs(a2) + np.abs(u1p) * f2)) / aW
    return Y, Yp, err + 4 * _EPS * mag, err_p + 4 * _EPS * mag_p, mag, mag_p


def _block_cumsum(values):
    """Cumulative sums along the last axis in blocks of ~sqrt(n): rounding ~2 sqrt(n) eps
    of the sum of |terms| instead of n eps."""
    n = values.shape[-1]
    size = max(1, int(math.isqrt(n)))
    blocks = -(-n // size)
    padded = np.zeros(values.shape[:-1] + (blocks * size,))
    padded[..., :n] = values
    padded = padded.reshape(values.shape[:-1] + (blocks, size))
    inner = np.cumsum(padded, axis=-1)
    offset = np.cumsum(inner[..., -1], axis=-1) - inner[..., -1]
    return (inner + offset[..., None]).reshape(values.shape[:-1] + (blocks * size,))[..., :n], \
        2 * (size + blocks) * _EPS


class _WeberFast:
    """Weber segment (alpha != 0) from t = 0 in double: x, x', absolute error bounds."""

    def __init__(self, fp: _FastParams):
        self.fp = fp
        self.sigma = 1.0 if fp.alpha > 0 else -1.0   # sign of tau (and of ds/dt)
        self.s0 = fp.omega0 / fp.r

    def omega_of(self, t):
        """|omega(t)|."""
        return np.abs(self.fp.omega0 + self.fp.alpha * t)

    def s_of(self, t):
        return self.omega_of(t) / self.fp.r

    def _phase(self, t, omega_t):
        """A bound on the phase accumulated over [0, t], for the rounding estimate
        (omega_t = |omega(t)|)."""
        fp = self.fp
        omega_max = np.maximum(abs(fp.omega0), omega_t)
        return t * (np.sqrt(abs(fp.kappa) + omega_max ** 2) + fp.r)

    def evaluate(self, t, basis='kummer'):
        """t: sorted array in the segment. Returns x, v, err_x, err_v."""
        if basis == 'uv':
            return self._evaluate_uv(t)
        fp = self.fp
        A, r, sigma = fp.A, fp.r, self.sigma
        omega_t = self.omega_of(t)
        s = omega_t / r
        n = s.size
        s0 = self.s0
        cells = _KummerCells(fp.nu, float(min(s.min(), s0)), float(max(s.max(), s0)))
        edges = cells.edges
        # (np.clip without its Python-level overhead)
        t_edges = np.minimum(np.maximum((r * edges - fp.omega0) / fp.alpha, 0.0), t[-1])
        by_time = t_edges.argsort(kind='stable')
        forced = fp.f != 0
        if forced:
            nodes = self._nodes(np.concatenate((t, t_edges)))
            s_nodes = self.s_of(nodes[0])
        else:
            s_nodes = np.zeros(0)
        ne = edges.size
        # s0, the outputs and the nodes in the cells holding them; each edge in both its
        # cells.
        where = np.concatenate(([s0], s, s_nodes, edges, edges))
        owner = np.concatenate((cells.cell_of(where[:where.size - 2 * ne]), np.arange(ne),
                                np.arange(1, ne + 1)))
        u_all, e2 = cells.evaluate(where, owner)
        a = owner[0]
        a1, a1p, a2, a2p = u_all[:, 0].tolist()
        ev0, ed0 = e2[:, 0].tolist()
        u = u_all[:, 1:n + 1]
        e = e2[:, 1:n + 1]
        au = np.abs(u)
        Y0 = fp.x0
        Y0p = sigma * (fp.v0 + A * fp.x0 / 2) / r
        X0, X0p = abs(Y0), abs(Y0p)
        # Homogeneous part in cell a's basis (W = 1): Y = k1 y1 + k2 y2; magnitudes
        # of the terms, and the first-order effect of the series' errors at s and s0.
        k1, k2 = Y0 * a2p - Y0p * a2, Y0p * a1 - Y0 * a1p
        m1 = X0 * abs(a2p) + X0p * abs(a2)
        m2 = X0 * abs(a1p) + X0p * abs(a1)
        c1 = X0 * (abs(a2p) + abs(a1p)) + X0p * (abs(a1) + abs(a2))
        c2 = X0 * ed0 + X0p * ev0
        defect = float(cells.defect[a])
        # x = e^{-At/2} Y and v = e^{-At/2} (sigma r Y' - (A/2) Y) are linear in u, and the
        # magnitudes of their terms and the s0 error terms linear in |u|: two products give
        # them all (on these short arrays each numpy call costs more than its arithmetic).
        # Rows from u: Y', Y, e^{At/2} v; from |u|: the magnitudes of Y and of e^{At/2} v,
        # the s0 terms of the errors of Y and Y'.
        half_A, sigma_r = A / 2, sigma * r
        from_u = np.array([[0, k1, 0, k2], [k1, 0, k2, 0],
                           [-half_A * k1, sigma_r * k1, -half_A * k2, sigma_r * k2]]) @ u
        from_au = np.array([[m1, 0, m2, 0], [half_A * m1, r * m1, half_A * m2, r * m2],
                            [c2, 0, c2, 0], [0, c2, 0, c2]]) @ au
        eY_eYp = e * c1 + from_au[2:] + defect * np.abs(from_u[1::-1])
        log_decay = -A * t / 2
        decay = np.exp(log_decay)
        x, v = from_u[1:] * decay
        mag_x, mag_v = from_au[:2] * decay
        err_x, err_v = (np.array([[1, 0], [half_A, r]]) @ eY_eYp) * decay
        # The solution's coefficients at the edges, one row per basis row y1, y1', y2, y2'.
        K_edges = np.exp(-A * t_edges / 2) * np.array([[k1], [k1], [k2], [k2]])
        if forced:
            nodes_slice = slice(n + 1, n + 1 + s_nodes.size)
            xp, vp, exp_, evp, mxp, mvp, j_edges = self._forced(
                u, au, e, nodes, u_all[:, nodes_slice], e2[0, nodes_slice],
                cells.defect[owner[nodes_slice]], n)
            x, v = x + xp, v + vp
            err_x, err_v = err_x + exp_, err_v + evp
            mag_x, mag_v = mag_x + mxp, mag_v + mvp
            g = fp.f / (sigma * r)
            K_edges = K_edges + (g * np.stack([-j_edges[1], j_edges[0]]))[[0, 0, 1, 1]]
        if ne:
            left = slice(where.size - 2 * ne, where.size - ne)
            right = slice(where.size - ne, where.size)
            mis, mis_p = self._mismatch(cells, t, log_decay, s, au, t_edges, by_time,
                                        u_all[:, left], u_all[:, right], e2[:, left], K_edges)
            err_x = err_x + mis
            err_v = err_v + r * mis_p + A / 2 * mis
        ax, av = np.abs(x), np.abs(v)
        size = np.maximum(ax, av / fp.rate)
        param = 16 * _EPS * (1 + self._phase(t, omega_t) + A * t) * size
        err_x = err_x + param + 4 * _EPS * mag_x + 2 * _EPS * ax
        err_v = err_v + fp.rate * param + 4 * _EPS * mag_v + 2 * _EPS * av
        return x, v, err_x, err_v

    def _mismatch(self, cells, t, log_decay, s, au, t_edges, by_time, uL, uR, eL, K):
        """Bounds on the error that the cell-to-cell mismatches cause at the output times:
        (on Y and on dY/ds, in x units). Each mismatch is an error solution from its edge
        on; it is carried to the outputs with the computed basis where that is well
        conditioned at the edge (oscillatory region), with the Gronwall bound elsewhere.
        au: |y1|, |y1'|, |y2|, |y2'| at the outputs; log_decay: -A t/2 there. K: the
        solution's coefficients K1, K1, K2, K2 at the edges (one per row of uL, uR)."""
        A = self.fp.A
        dF = uR - uL
        aL = np.abs(uL)
        aF = np.abs(uR) + aL
        aK = np.abs(K)
        absK = aK[:2] + aK[2:]   # |K1| + |K2|, twice
        # Measured mismatch, plus rounding of the differences and the series' error on
        # both sides of the edge; rows: on Y ((y1, y1') K1 + (y2, y2') K2) and on Y'.
        dFK = dF * K
        aY, aYp = (np.abs(dFK[:2] + dFK[2:])
                   + (2 * eL + _EPS * (aF[:2] + aF[2:])) * absK)
        k_e = _scale(cells.edges, cells.lam)
        basis = np.hypot(aL[0], aL[1] / k_e) * np.hypot(aL[2], aL[3] / k_e) * k_e <= 10.0
        # Basis route: coefficients |adj F(e)| |dZ| (W = 1), then |F(s)| at the outputs;
        # rows |y2'| aY + |y2| aY' and |y1'| aY + |y1| aY'.
        w = aL[3::-2] * aY + aL[2::-2] * aYp
        gronwall = not basis.all()
        if gronwall:
            N = np.hypot(aY, aYp / k_e)
            w = np.concatenate((w * basis, (N * ~basis)[None, :]))
        logs = np.log(w) + A * t_edges / 2
        if gronwall:
            logs[2] -= self.sigma * cells.gronwall(cells.edges) / 2
        logs[np.isnan(logs)] = np.inf
        # Running log-sums over the edges in time order, after a column -inf for the
        # outputs that no edge precedes; count = the edges before each output.
        cum = np.empty((logs.shape[0], by_time.size + 1))
        cum[:, 0] = -np.inf
        np.logaddexp.accumulate(logs.take(by_time, axis=1), axis=1, out=cum[:, 1:])
        count = t_edges.take(by_time).searchsorted(t, side='right')
        W = np.exp(cum.take(count, axis=1) + log_decay)
        err_Y = au[0] * W[0] + au[2] * W[1]
        err_Yp = au[1] * W[0] + au[3] * W[1]
        if gronwall:
            NG = W[2] * np.exp(self.sigma * cells.gronwall(s) / 2)
            err_Y = err_Y + NG
            err_Yp = err_Yp + _scale(s, cells.lam) * NG
        return err_Y, err_Yp

    def _evaluate_uv(self, t):
        fp = self.fp
        A, r, sigma = fp.A, fp.r, self.sigma
        omega_t = self.omega_of(t)
        u_all, e_all = _weber_uv(fp.nu, np.append(omega_t / r, self.s0))
        Y0 = fp.x0
        Y0p = sigma * (fp.v0 + A * fp.x0 / 2) / r
        Y, Yp, eY, eYp, mY, mYp = _propagate(u_all[:, :-1], e_all[:, :-1], u_all[:, -1],
                                             e_all[:, -1], _WEBER_WRONSKIAN, Y0, Y0p)
        decay = np.exp(-A * t / 2)
        x = decay * Y
        v = decay * (sigma * r * Yp - A / 2 * Y)
        size = np.maximum(np.abs(x), np.abs(v) / fp.rate)
        param = 16 * _EPS * (1 + self._phase(t, omega_t) + A * t) * size
        err_x = decay * eY + param + 2 * _EPS * np.abs(x)
        err_v = decay * (r * eYp + A / 2 * eY) + fp.rate * param + 2 * _EPS * np.abs(v)
        return x, v, err_x, err_v

    # -- forcing: J~_i(t) = integral over [0, t] of e^{-A (t - t')/2} u_i(s(t')) dt' -----
    def _nodes(self, t):
        """Gauss-Legendre nodes on pieces of [0, max t] that end at every time in t.
        Returns nodes, weights, piece ends, and for each t its last piece (-1 at t = 0)."""
        fp = self.fp
        ends = np.unique(np.concatenate(([0.0], t)))
        a, b = ends[:-1], ends[1:]
        omega_max = np.maximum(np.abs(fp.omega0 + fp.alpha * a), np.abs(fp.omega0 + fp.alpha * b))
        rate = (fp.A / 2 + np.sqrt(abs(fp.kappa) + omega_max ** 2)
                + np.cbrt(2 * abs(fp.alpha) * omega_max) + fp.r)
        count = np.maximum(1, np.ceil((b - a) * rate / _GL_REACH)).astype(np.int64)
        gap = np.repeat(np.arange(a.size), count)
        first = np.repeat(np.cumsum(count) - count, count)
        j = np.arange(gap.size) - first
        width = ((b - a) / count)[gap]
        lo = a[gap] + j * width
        hi = np.where(j == count[gap] - 1, b[gap], lo + width)
        width = hi - lo
        x_gl, w_gl = np.polynomial.legendre.leggauss(_GL_NODES)
        t_nodes = (lo[:, None] + (x_gl[None, :] + 1) / 2 * width[:, None]).ravel()
        weights = (w_gl[None, :] / 2 * width[:, None]).ravel()
        last_piece = np.append(np.cumsum(count) - 1, -1)   # (the -1 only for t = 0 alone)
        gap_of_t = np.searchsorted(ends, t) - 1
        piece_of_t = np.where(gap_of_t >= 0, last_piece[np.maximum(gap_of_t, 0)], -1)
        return t_nodes, weights, hi, piece_of_t

    def _forced(self, u, au, e, nodes, un, en, node_defect, n):
        """Particular solution at the n output times (and J~ at the edges after them)."""
        fp = self.fp
        A, r, sigma = fp.A, fp.r, self.sigma
        t_nodes, weights, piece_end, piece_of_t = nodes
        n_pieces = piece_end.size
        if n_pieces == 0:   # every time is t = 0: no forcing yet
            zero = np.zeros(n)
            return zero, zero, zero, zero, zero, zero, np.zeros((2, piece_of_t.size - n))
        p_nodes = np.repeat(np.arange(n_pieces), _GL_NODES)
        w = weights * np.exp(-A * (piece_end[p_nodes] - t_nodes) / 2)
        a1, a2 = np.abs(un[0]), np.abs(un[2])
        rows = np.stack([un[0], un[2], a1, a2, en, node_defect * a1, node_defect * a2])
        piece = (rows * w).reshape(rows.shape[0], n_pieces, _GL_NODES).sum(axis=2)
        if A * piece_end[-1] / 2 < 600:
            grow = np.exp(A * piece_end / 2)
            cum, level = _block_cumsum(piece * grow)
            cum = cum / grow
        else:  # long, strongly damped span: accumulate with the decay per piece
            cum = np.empty_like(piece)
            acc = np.zeros(rows.shape[0])
            previous = 0.0
            for i in range(n_pieces):
                acc = acc * math.exp(-A * (piece_end[i] - previous) / 2) + piece[:, i]
                cum[:, i] = acc
                previous = piece_end[i]
            level = n_pieces * _EPS
        at = np.where(piece_of_t[None, :] >= 0, cum[:, np.maximum(piece_of_t, 0)], 0.0)
        j1, j2, m1, m2, ej, d1, d2 = at[:, :n]
        ej = ej + (level + _GL_ACCURACY) * np.maximum(m1, m2)
        g = fp.f / (sigma * r)
        G = abs(g)
        u1, u1p, u2, u2p = u
        ev, ed = e
        xp = g * (u2 * j1 - u1 * j2)
        q1 = sigma * r * u1p - A / 2 * u1
        q2 = sigma * r * u2p - A / 2 * u2
        vp = g * (q2 * j1 - q1 * j2)
        aq1, aq2 = np.abs(q1), np.abs(q2)
        aj = np.abs(j1) + np.abs(j2)
        mag_x = G * (au[2] * m1 + au[0] * m2)
        mag_v = G * (aq2 * m1 + aq1 * m2)
        err_x = G * (ev * aj + (au[0] + au[2]) * ej + au[2] * d1 + au[0] * d2)
        err_v = G * ((r * ed + A / 2 * ev) * aj + (aq1 + aq2) * ej + aq2 * d1 + aq1 * d2)
        j_edges = at[:2, n:]
        return xp, vp, err_x, err_v, mag_x, mag_v, j_edges


# -- constant omega --------------------------------------------------------------------
def _step_series(A, K, u):
    """Phi(u) by its Taylor series, for (A/2 + sqrt|Omega^2|) u <= 2: Phi'' + A Phi' +
    K Phi = 1, Phi(0) = Phi'(0) = 0. Returns Phi and the sum of |terms|."""
    coeffs = [0.0, 0.0, 0.5]
    for k in range(1, 40):   # coefficient of u^(k+2)
        coeffs.append(-(A * (k + 1) * coeffs[k + 1] + K * coeffs[k]) / ((k + 2) * (k + 1)))
    value = np.zeros_like(u)
    mag = np.zeros_like(u)
    for c in reversed(coeffs):
        value = value * u + c
        mag = mag * u + abs(c)
    return value, mag


def _constant_fast(fp: _FastParams, u, x_s, v_s, ex_s=0.0, ev_s=0.0):
    """Constant-omega segment from (x_s, v_s) at u = 0 (errors ex_s, ev_s): x, v, errors.

    e^{-Au/2} cos, sin/Omega for Omega^2 > 0; for Omega^2 <= 0, with w = sqrt(-Omega^2)
    and lambda+ = -K/(A/2 + w) (= w - A/2 without cancellation),
    e^{-Au/2} cosh(wu) = e^{lambda+ u} (1 + e^{-2wu})/2 and
    e^{-Au/2} sinh(wu)/w = e^{lambda+ u} u exprel(-2wu): both continuous through w = 0.
    """
    if not np.any(u):  # only the start itself (e.g. a time exactly at the stop)
        shape = np.shape(u)
        return (np.full(shape, float(x_s)), np.full(shape, float(v_s)),
                np.full(shape, ex_s + 2 * _EPS * abs(x_s)),
                np.full(shape, ev_s + 2 * _EPS * abs(v_s)))
    A, K, om2, f = fp.A, fp.K, fp.omega_sq, fp.f
    exprel = _special().exprel
    if om2 > 0:
        w = math.sqrt(om2)
        decay = np.exp(-A * u / 2)
        EC = decay * np.cos(w * u)
        ES = decay * np.sin(w * u) / w
        lam_plus = None
    else:
        w = math.sqrt(-om2)
        lam_plus = -K / (A / 2 + w) if A / 2 + w > 0 else 0.0
        grow = np.exp(lam_plus * u)
        EC = grow * (1 + np.exp(-2 * w * u)) / 2
        ES = grow * u * exprel(-2 * w * u)
    lam_max = A / 2 + w
    half = A / 2
    # x = x_s x1 + v_s x2 with x1 = EC + (A/2) ES, x2 = ES (solutions from (1, 0) and
    # (0, 1)); x' = x_s x1' + v_s x2' with x1' = -K ES, x2' = EC - (A/2) ES.
    x = x_s * EC + (x_s * half + v_s) * ES
    v = v_s * EC - (x_s * K + v_s * half) * ES
    aEC, aES = np.abs(EC), np.abs(ES)
    ax, av = abs(x_s), abs(v_s)
    # Rounding (8 eps of the terms) and the start state's errors, carried by x1, x2.
    err_x = ((8 * _EPS * ax + ex_s) * aEC
             + (8 * _EPS * (ax * half + av) + ex_s * half + ev_s) * aES)
    err_v = (8 * _EPS * av + ev_s) * aEC + (8 * _EPS * (ax * abs(K) + av * half)
                                            + ex_s * abs(K) + ev_s * half) * aES
    if f != 0:
        phi = np.empty_like(u)
        phi_mag = np.empty_like(u)
        small = lam_max * u <= 2
        phi[small], phi_mag[small] = _step_series(A, K, u[small])
        rest = ~small
        if lam_plus is not None and w > 0:
            # Divided difference of e^{lambda u} at (0, lambda+, lambda-).
            split = rest & (w * u >= 0.5)
            lam_minus = -A / 2 - w
            ub = u[split]
            e_plus, e_minus = exprel(lam_plus * ub), exprel(lam_minus * ub)
            phi[split] = ub * (e_plus - e_minus) / (2 * w)
            phi_mag[split] = ub * (np.abs(e_plus) + np.abs(e_minus)) / (2 * w)
            rest = rest & ~split
        # The rest has K != 0 (K = 0 gives w = A/2: the series or the split above).
        x1 = EC[rest] + half * ES[rest]
        phi[rest] = (1 - x1) / K
        phi_mag[rest] = (1 + np.abs(x1)) / abs(K)
        x = x + f * phi
        v = v + f * ES
        err_x = err_x + 8 * _EPS * abs(f) * phi_mag
        err_v = err_v + 8 * _EPS * abs(f) * aES
    ax, av = np.abs(x), np.abs(v)
    # Rounding of the parameters: eps times the phase and decay accumulated over u.
    param = 16 * _EPS * (1 + (lam_max + w) * u) * np.maximum(ax, av / fp.rate)
    err_x = err_x + param + 2 * _EPS * ax
    err_v = err_v + fp.rate * param + 2 * _EPS * av
    return x, v, err_x, err_v


# -- public API --------------------------------------------------------------------------
@dataclass(frozen=True)
class FastEvaluation:
    """Result of closed_form_fast, arrays shaped like t.

    x, xdot: m, m/s. error_estimate: estimated error of the double-precision evaluation
    relative to the state size max(|x|, |x'|/rate) (inf where it could not be formed).
    fell_back: True where the value comes from mpmath (ClosedFormSolution).
    """

    x: np.ndarray
    xdot: np.ndarray
    error_estimate: np.ndarray
    fell_back: np.ndarray
    rtol: float

    @property
    def fallback_fraction(self) -> float:
        return float(np.mean(self.fell_back)) if self.fell_back.size else 0.0


def closed_form_fast(params: RigParams, t, *, fallback: bool = True,
                     rtol: float = FAST_RTOL) -> FastEvaluation:
    """x(t), x'(t) in double precision (scipy.special) with a per-point error estimate.

    fallback=True (what closed_form(..., method='auto') uses): every point whose estimate
    exceeds rtol (relative to the state size), or that lies outside the fast path's
    domain, is evaluated by ClosedFormSolution (mpmath) instead. fallback=False returns
    the double values as they are, with their estimates.
    """
    params.require_paper_model('the closed form')  # the richer model has none
    times = np.asarray(t, dtype=float)
    flat = times.ravel()
    n = flat.size
    ordered = n < 2 or bool((flat[1:] >= flat[:-1]).all())
    if n:
        # Sorted times (no nan among them, unless n = 1) have their extremes at the ends;
        # otherwise min and max tell (nan if any time is).
        lo, hi = (flat[0], flat[-1]) if ordered else (flat.min(), flat.max())
        if not (lo >= 0 and hi < math.inf):
            raise ValueError('times must be finite and >= 0 s')
    order = None if ordered else np.argsort(flat, kind='stable')
    ts = flat if ordered else flat[order]
    fp = _FastParams(params)
    # One errstate for the whole double-precision evaluation (the private functions it
    # calls rely on it, rather than set their own): inf and nan are expected there and
    # handled.
    with np.errstate(all='ignore'):
        if n == 0 or (not fp.constant_only and not _KUMMER_NU[0] <= fp.nu <= _KUMMER_NU[1]):
            # Nothing to do, or outside the fast path's domain: every point to mpmath.
            x, v = np.full(n, np.nan), np.full(n, np.nan)
            estimate = np.full(n, np.inf)
        elif fp.constant_only:
            x, v, ex, ev = _constant_fast(fp, ts, fp.x0, fp.v0)
            estimate = _relative(fp, x, v, ex, ev)
        else:
            x, v, estimate = _braked_fast(fp, ts, rtol)
    fell_back = np.zeros(n, dtype=bool)
    if fallback:
        bad = ~(estimate <= rtol)
        if bad.any():
            states = ClosedFormSolution(params).states(ts[bad].tolist())
            x[bad] = [float(state[0]) for state in states]
            v[bad] = [float(state[1]) for state in states]
            fell_back = bad
    if not ordered:
        out = [np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=bool)]
        for target, source in zip(out, (x, v, estimate, fell_back)):
            target[order] = source
        x, v, estimate, fell_back = out
    shape = times.shape
    return FastEvaluation(x.reshape(shape), v.reshape(shape), estimate.reshape(shape),
                          fell_back.reshape(shape), rtol)


def _braked_fast(fp, ts, rtol):
    """x, x', estimate at the sorted times ts (alpha != 0): the Weber segment up to the
    stop, the constant-omega segment after it."""
    weber = _WeberFast(fp)
    n = ts.size
    stop = fp.t_stop
    before = n if stop is None else int(ts.searchsorted(stop))
    # The Weber segment's last point is the stop (an output time, or appended).
    if before == n:
        t_weber = ts
    elif ts[before] == stop:
        t_weber = ts[:before + 1]
    else:
        t_weber = np.append(ts[:before], stop)
    x, v, ex, ev = weber.evaluate(t_weber)
    # If the only time from the stop on is the stop itself (then the last Weber point),
    # the constant segment is empty: _constant_fast (u = 0) would return the stop state
    # with 2 eps of rounding added, which estimate_now adds instead. The rescue sees the
    # Weber errors without it, as before (a point that this rounding alone uncertifies,
    # it leaves alone).
    stop_only = before == n - 1 and ts[-1] == stop

    def estimate_now():
        if not stop_only:
            return _relative(fp, x, v, ex, ev)
        ex_out, ev_out = ex.copy(), ev.copy()
        ex_out[-1] += 2 * _EPS * abs(x[-1])
        ev_out[-1] += 2 * _EPS * abs(v[-1])
        return _relative(fp, x, v, ex_out, ev_out)

    estimate = estimate_now()
    if fp.f == 0 and not (estimate <= rtol).all():
        _rescue_with_uv(weber, t_weber, x, v, ex, ev, rtol)
        estimate = estimate_now()
    if before < n and not stop_only:   # the stop state (the last Weber value) starts omega = 0
        xc, vc, exc, evc = _constant_fast(fp, ts[before:] - stop, x[-1], v[-1], ex[-1], ev[-1])
        x = np.concatenate((x[:before], xc))
        v = np.concatenate((v[:before], vc))
        estimate = np.concatenate((estimate[:before], _relative(fp, xc, vc, exc, evc)))
    return x, v, estimate


def _relative(fp, x, v, ex, ev):
    """Estimated error relative to max(|x|, |x'|/rate); inf where it cannot be formed
    (not finite, or a state too small for relative digits), 0 for an exact zero."""
    size = np.maximum(np.abs(x), np.abs(v) / fp.rate)
    estimate = np.maximum(ex, ev / fp.rate) / size
    # Usually every size is finite and >= 1e-290 and no estimate nan: three reductions
    # tell (min and max are nan if any element is); the rest only when needed.
    if size.size and not (size.min() >= 1e-290 and size.max() < math.inf
                          and not math.isnan(estimate.max())):
        tiny = ~(size >= 1e-290)
        if tiny.any():
            exact_zero = (size == 0) & (ex == 0) & (ev == 0)
            estimate[tiny] = np.where(exact_zero[tiny], 0.0, np.inf)
        estimate[np.isnan(estimate) | np.isinf(size)] = np.inf
    return estimate


def _rescue_with_uv(weber: _WeberFast, t, x, v, ex, ev, rtol):
    """Unforced points the Kummer pair cannot certify: try the (U, V) pair where trusted."""
    fp = weber.fp
    bad = ~(_relative(fp, x, v, ex, ev) <= rtol)
    if (not np.any(bad) or not _WEBER_NU[0] <= fp.nu <= _WEBER_NU[1]
            or not _weber_s_min(fp.nu) <= weber.s0 <= _WEBER_SMAX):
        return
    s = weber.s_of(t)
    try_uv = bad & (s >= _weber_s_min(fp.nu)) & (s <= _WEBER_SMAX)
    if not np.any(try_uv):
        return
    idx = np.flatnonzero(try_uv)
    xu, vu, exu, evu = weber.evaluate(t[idx], basis='uv')
    better = _relative(fp, xu, vu, exu, evu) < _relative(fp, x[idx], v[idx], ex[idx], ev[idx])
    idx = idx[better]
    x[idx], v[idx], ex[idx], ev[idx] = xu[better], vu[better], exu[better], evu[better]
