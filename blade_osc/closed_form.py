"""Closed-form solution of the bead's motion along the rod, evaluated in mpmath.

The x-equation (the paper's (equadinn) with ERRATA #3, #4) is

    x'' + A x' + (k2/m - omega(t)^2) x = f,   A = damping/mass, f = axial_force/mass,

with the brake law omega(t) = omega0 + alpha t, alpha = -brake_torque/shaft_inertia.
A brake (brake_torque > 0) stops the shaft at t_stop = omega0/|alpha| and holds it at
omega = 0 afterwards; a driving torque never stops; no torque keeps omega0.

The time axis splits into at most two segments:

* Weber segment (alpha != 0, from t = 0 until t_stop or for ever). With x = e^{-At/2} y
  and tau = sqrt|alpha| (t - t*), t* = -omega0/alpha (so omega = alpha (t - t*)),
  y_tau_tau = (tau^2 - (2 nu + 1)) y, nu = kappa/(2|alpha|) - 1/2, kappa = k2/m - A^2/4.
  The basis is the even/odd Kummer pair
      y1 = e^{-tau^2/2} 1F1(-nu/2; 1/2; tau^2),  y2 = tau e^{-tau^2/2} 1F1((1-nu)/2; 3/2; tau^2),
  which has W_tau = 1 for every nu. The paper's pair (H_nu, 1F1) is proportional when nu
  is an even integer (ERRATA #11), so it is not used. The constant force enters by
  variation of constants; its two integrals J1, J2 have no closed form and are
  accumulated with mpmath.quad between the sorted output times (linear cost). The
  paper's Fourier-Bessel expansion of the integrand (ERRATA #18) converges far too
  slowly to be a reference; test_closed_form.py measures how far.
* Constant-omega segment (alpha = 0 from t = 0, a brake with omega0 = 0, or after
  t_stop with omega = 0): constant coefficients, elementary functions (ERRATA #12).

Everything runs in mpmath at a working precision above the requested one. Each
evaluation measures its own cancellation (the size of the terms summed against the
size of the result) and, if fewer than `dps` digits would survive, the solution is
rebuilt at a higher precision and evaluated again. So the digits are real even where
the Kummer functions are huge (|tau| large) and the state is small.

closed_form_fast (and closed_form(..., method='auto')) at the end of this module evaluates
the same closed form in double precision with scipy.special, estimates its error point by
point and uses ClosedFormSolution wherever 1e-10 (relative to the state size) is not
certified; closed_form's default stays this mpmath path.
"""
from __future__ import annotations

import bisect
import math

import mpmath
import numpy as np

from .params import RigParams

DEFAULT_DPS = 40

# Digits kept in reserve above the requested ones, and the ceiling for the automatic
# precision increase (beyond it the problem is too ill-conditioned to be worth it).
_GUARD_DPS = 10
_MAX_EXTRA_DPS = 2000
# mpmath's default (6000 series terms) gives up once nu and tau^2 pass a few thousand,
# i.e. for |alpha| below ~1e-4 k2/m. More terms reach |alpha| ~ 3e-5 k2/m at about 10 s
# per output time; slower shafts raise mpmath.libmp.NoConvergence.
_MAX_TERMS = 10 ** 6


def stop_time(params: RigParams) -> float | None:
    """Time t_stop (s) at which a brake halts the shaft, or None if omega never stops.

    None also when omega0 = 0 and a brake is applied: the shaft is already at rest
    and a brake never reverses it.
    """
    if params.brake_torque > 0.0 and params.omega0 > 0.0:
        return params.omega0 / -params.angular_accel
    return None


class _WeberSegment:
    """omega = alpha (t - t*), alpha != 0, starting at t = 0 from (x0, v0).

    All attributes are mpf at the precision active when it was built; call its
    methods under the same precision.
    """

    def __init__(self, A, k2m, alpha, omega0, f, x0, v0):
        self.A, self.alpha, self.f = A, alpha, f
        self.r = mpmath.sqrt(abs(alpha))          # d tau / d t
        self.t_star = -omega0 / alpha              # where omega (the straight line) is 0
        kappa = k2m - A * A / 4
        self.nu = kappa / (2 * abs(alpha)) - mpmath.mpf(1) / 2
        # Initial constants: W(0) = r (W_tau = 1, e^{-A*0} = 1), fitted to (x0, v0).
        x1, d1, x2, d2 = self.basis(mpmath.mpf(0))
        self.C1 = (x0 * d2 - v0 * x2) / self.r
        self.C2 = (v0 * x1 - x0 * d1) / self.r
        # J(t) = J1 + i J2 at the times already reached; integrating from the nearest
        # one keeps repeated and sorted evaluations cheap.
        self._j_times = [mpmath.mpf(0)]
        self._j_values = [mpmath.mpc(0)]

    def tau(self, t):
        return self.r * (t - self.t_star)

    def kummer(self, tau):
        """y1, dy1/dtau, y2, dy2/dtau of the even/odd pair at tau."""
        nu, z = self.nu, tau * tau
        gauss = mpmath.exp(-z / 2)
        half = mpmath.mpf(1) / 2
        m1 = mpmath.hyp1f1(-nu / 2, half, z, maxterms=_MAX_TERMS)
        m2 = mpmath.hyp1f1((1 - nu) / 2, 3 * half, z, maxterms=_MAX_TERMS)
        # d/dz 1F1(a; b; z) = (a/b) 1F1(a+1; b+1; z), with dz/dtau = 2 tau.
        m1_next = mpmath.hyp1f1(1 - nu / 2, 3 * half, z, maxterms=_MAX_TERMS)
        m2_next = mpmath.hyp1f1((3 - nu) / 2, 5 * half, z, maxterms=_MAX_TERMS)
        y1 = gauss * m1
        y1p = tau * gauss * (-2 * nu * m1_next - m1)
        y2 = tau * gauss * m2
        y2p = gauss * ((1 - z) * m2 + 2 * (1 - nu) / 3 * z * m2_next)
        return y1, y1p, y2, y2p

    def basis(self, t):
        """x1, x1', x2, x2' with x_i = e^{-At/2} y_i(tau(t)); W(t) = r e^{-At}."""
        y1, y1p, y2, y2p = self.kummer(self.tau(t))
        decay = mpmath.exp(-self.A * t / 2)
        half_A, r = self.A / 2, self.r
        return (decay * y1, decay * (r * y1p - half_A * y1),
                decay * y2, decay * (r * y2p - half_A * y2))

    def _integrand(self, s):
        # e^{As/2} (y1 + i y2): one quadrature gives both J1 and J2.
        tau = self.tau(s)
        z = tau * tau
        weight = mpmath.exp(self.A * s / 2 - z / 2)
        y1 = mpmath.hyp1f1(-self.nu / 2, mpmath.mpf(1) / 2, z, maxterms=_MAX_TERMS)
        y2 = tau * mpmath.hyp1f1((1 - self.nu) / 2, mpmath.mpf(3) / 2, z, maxterms=_MAX_TERMS)
        return mpmath.mpc(weight * y1, weight * y2)

    def _piece_length(self, t):
        # A few local time scales of the integrand, so Gauss-Legendre converges
        # within a few degrees: oscillation or growth sqrt|kappa - omega^2| <=
        # sqrt(|kappa| + omega^2), the weight e^{As/2}, and the variation of omega.
        omega = self.alpha * (t - self.t_star)
        rate = self.A / 2 + mpmath.sqrt(abs(self.nu * 2 + 1) * self.r ** 2 + omega ** 2) + self.r
        return 4 / rate

    def _quad(self, a, b, depth=0):
        value, error = mpmath.quad(self._integrand, [a, b], method='gauss-legendre', error=True)
        scale = max(abs(value), mpmath.mpf(2) ** (-mpmath.mp.prec // 2) * (b - a))
        if error > scale * mpmath.eps * 2 ** 16 and depth < 12:
            mid = (a + b) / 2
            return self._quad(a, mid, depth + 1) + self._quad(mid, b, depth + 1)
        return value

    def forcing_integrals(self, t):
        """J1(t), J2(t): integrals over [0, t] of e^{As/2} y_i(tau(s)) ds."""
        index = bisect.bisect_right(self._j_times, t) - 1
        start, value = self._j_times[index], self._j_values[index]
        if t > start:
            # Step from the nearest known time in pieces of a few time scales.
            a = start
            while a < t:
                b = min(t, a + self._piece_length(a))
                value += self._quad(a, b)
                a = b
            self._j_times.insert(index + 1, t)
            self._j_values.insert(index + 1, value)
        return value.real, value.imag

    def evaluate(self, t):
        """(x, x', magnitude of the x terms, magnitude of the x' terms) at t."""
        x1, d1, x2, d2 = self.basis(t)
        terms_x = [self.C1 * x1, self.C2 * x2]
        terms_v = [self.C1 * d1, self.C2 * d2]
        if self.f != 0:
            # Variation of constants with W(s) = r e^{-As}, zero state at t = 0:
            # x_p = (f/r) (x2 J1 - x1 J2), x_p' = (f/r) (x2' J1 - x1' J2).
            j1, j2 = self.forcing_integrals(t)
            g = self.f / self.r
            terms_x += [g * x2 * j1, -g * x1 * j2]
            terms_v += [g * d2 * j1, -g * d1 * j2]
        return (mpmath.fsum(terms_x), mpmath.fsum(terms_v),
                max(abs(v) for v in terms_x), max(abs(v) for v in terms_v))


class _ConstantOmegaSegment:
    """omega = omega_c constant from t_start with state (x_s, v_s).

    x'' + A x' + K x = f, K = k2/m - omega_c^2, Omega^2 = K - A^2/4 (may be <= 0).
    """

    def __init__(self, A, k2m, omega_c, f, t_start, x_s, v_s):
        self.A, self.f, self.t_start, self.x_s, self.v_s = A, f, t_start, x_s, v_s
        self.K = k2m - omega_c * omega_c
        self.omega_sq = self.K - A * A / 4

    def _ecs(self, u):
        """e^{-Au/2}, C(u) = cos(Omega u), S(u) = sin(Omega u)/Omega.

        The cosh/sinh forms for Omega^2 < 0 and C = 1, S = u at Omega = 0 are the same
        entire functions of Omega^2; sin(Omega u)/Omega has no cancellation for small
        Omega, so near-critical damping needs no special case.
        """
        decay = mpmath.exp(-self.A * u / 2)
        if self.omega_sq > 0:
            w = mpmath.sqrt(self.omega_sq)
            return decay, mpmath.cos(w * u), mpmath.sin(w * u) / w
        if self.omega_sq < 0:
            w = mpmath.sqrt(-self.omega_sq)
            return decay, mpmath.cosh(w * u), mpmath.sinh(w * u) / w
        return decay, mpmath.mpf(1), u

    def basis(self, t):
        """x1, x1', x2, x2': the solutions from (1, 0) and (0, 1) at t_start."""
        decay, c, s = self._ecs(t - self.t_start)
        half_A = self.A / 2
        # d/du of E C = E (-A/2 C - Omega^2 S) and of E S = E (C - A/2 S).
        return (decay * (c + half_A * s), -decay * self.K * s,
                decay * s, decay * (c - half_A * s))

    def _step_response(self, u, decay, c, s):
        """Terms summing to Phi(u): Phi'' + A Phi' + K Phi = 1, Phi(0) = Phi'(0) = 0."""
        A, K = self.A, self.K
        if K != 0:
            # (1 - x1(u))/K. Cancels when K is tiny; the caller sees it in the terms.
            terms = [1 / K, -decay * (c + A / 2 * s) / K]
        elif A != 0:
            # x'' + A x' = 1: u/A - (1 - e^{-Au})/A^2.
            terms = [u / A, -(1 - mpmath.exp(-A * u)) / (A * A)]
        else:
            terms = [u * u / 2]
        return terms

    def evaluate(self, t):
        u = t - self.t_start
        decay, c, s = self._ecs(u)
        A, K, x_s, v_s = self.A, self.K, self.x_s, self.v_s
        terms_x = [decay * x_s * c, decay * (v_s + A * x_s / 2) * s]
        terms_v = [decay * v_s * c, -decay * (A * v_s / 2 + K * x_s) * s]
        if self.f != 0:
            terms_x += [self.f * v for v in self._step_response(u, decay, c, s)]
            terms_v += [self.f * decay * s]  # Phi' = e^{-Au/2} S
        return (mpmath.fsum(terms_x), mpmath.fsum(terms_v),
                max(abs(v) for v in terms_x), max(abs(v) for v in terms_v))


class ClosedFormSolution:
    """High-precision closed-form solution x(t) for one RigParams.

    Results are mpf with at least `dps` significant digits relative to the size of the
    state |(x, x'/rate)| at that time (rate is a natural frequency of the rig, so x and
    x' are compared in the same unit). Times are in s and may be mpf (for mpmath.diff).
    states() is the batch call: one pass over the sorted times. t_stop is the brake stop
    (mpf, exactly where the segments switch) or None.
    """

    def __init__(self, params: RigParams, dps: int = DEFAULT_DPS):
        params.require_paper_model('the closed form')  # the richer model has none
        if dps < 5:
            raise ValueError(f'dps = {dps}: need at least 5 digits')
        self.params = params
        self.dps = int(dps)
        self._work_dps = self.dps + _GUARD_DPS
        self._build()

    # -- construction -----------------------------------------------------------
    def _build(self):
        p = self.params
        with mpmath.workdps(self._work_dps):
            mpf = mpmath.mpf
            mass = mpf(p.mass)
            A = mpf(p.damping) / mass
            k2m = mpf(p.k2) / mass
            f = mpf(p.axial_force) / mass
            omega0 = mpf(p.omega0)
            alpha = -mpf(p.brake_torque) / mpf(p.shaft_inertia)
            x0, v0 = mpf(p.x0), mpf(p.v0)
            # Compares x' with x in evaluate's loss estimate; any positive rate works.
            self._rate = mpmath.sqrt(k2m + omega0 ** 2 + abs(alpha) + A ** 2) or mpmath.mpf(1)
            self._weber = None
            self._stop_loss = 0.0
            # Where the brake stops the shaft (mpf, exactly as used), or None.
            self.t_stop = None
            if alpha == 0 or (p.brake_torque > 0 and p.omega0 == 0):
                # Constant omega0, or a shaft at rest that the brake keeps at rest.
                omega_c = omega0 if alpha == 0 else mpmath.mpf(0)
                self._constant = _ConstantOmegaSegment(A, k2m, omega_c, f, mpmath.mpf(0), x0, v0)
                self._t_switch = mpmath.mpf(0)
                return
            t_end = None if stop_time(p) is None else omega0 / -alpha
            self._weber = _WeberSegment(A, k2m, alpha, omega0, f, x0, v0)
            # The omega = 0 segment after a brake stop starts from the Weber state at
            # t_stop; it is built on first use, so times before the stop never pay for
            # the forcing quadrature up to t_stop.
            self._constant = None
            self._t_switch = t_end
            self.t_stop = t_end
            self._segment_args = (A, k2m, f)

    def _loss(self, x, v, mag_x, mag_v) -> float:
        """Decimal digits lost to cancellation in one evaluation."""
        size = max(abs(x), abs(v) / self._rate)
        terms = max(mag_x, mag_v / self._rate)
        if terms == 0:
            return 0.0
        if size == 0:
            return float(self._work_dps)  # all digits cancelled
        return max(0.0, float(mpmath.log10(terms / size)))

    def _segment(self, t):
        if self._t_switch is None or t < self._t_switch:
            return self._weber
        if self._constant is None:  # first time past a brake stop
            x_s, v_s, mag_x, mag_v = self._weber.evaluate(self._t_switch)
            self._stop_loss = self._loss(x_s, v_s, mag_x, mag_v)
            A, k2m, f = self._segment_args
            self._constant = _ConstantOmegaSegment(A, k2m, mpmath.mpf(0), f, self._t_switch,
                                                   x_s, v_s)
        return self._constant

    def _check_time(self, t):
        if not mpmath.isfinite(t) or t < 0:
            raise ValueError(f't = {t} s: times must be finite and >= 0')

    # -- evaluation --------------------------------------------------------------
    def states(self, times) -> list[tuple]:
        """[(x, x')] in m, m/s at `times` (any order; returned in the same order)."""
        times = list(times)
        while True:
            with mpmath.workdps(self._work_dps):
                ts = [mpmath.mpf(t) for t in times]
                for t in ts:
                    self._check_time(t)
                # Sorted, so the forcing integrals advance monotonically (linear cost).
                order = sorted(range(len(ts)), key=ts.__getitem__)
                results = [None] * len(ts)
                worst = 0.0
                for i in order:
                    segment = self._segment(ts[i])
                    x, v, mag_x, mag_v = segment.evaluate(ts[i])
                    loss = self._loss(x, v, mag_x, mag_v)
                    if segment is self._constant and self._t_switch is not None:
                        loss += self._stop_loss  # its start state carries the Weber error
                    worst = max(worst, loss)
                    results[i] = (x, v)
            if worst <= self._work_dps - self.dps:
                return results
            extra = math.ceil(worst) + _GUARD_DPS
            if extra > _MAX_EXTRA_DPS:
                raise ArithmeticError(
                    f'closed form loses {worst:.0f} digits to cancellation; '
                    'the problem is too ill-conditioned for this evaluation')
            self._work_dps = self.dps + extra
            self._build()

    def state(self, t) -> tuple:
        """(x, x') in m, m/s at time t (s)."""
        return self.states([t])[0]

    def basis(self, t) -> tuple:
        """x1, x1', x2, x2' of the fundamental system used at time t.

        Weber segment: x_i = e^{-At/2} y_i(tau(t)), W = sqrt|alpha| e^{-At}.
        Constant-omega segment: the solutions from (1, 0) and (0, 1) at its start,
        W = e^{-A (t - t_start)}. Either way W(t) = W(t_s) e^{-A (t - t_s)} (Abel).
        Values are at the current working precision, without the cancellation check
        of states(): x1 x2' can exceed W by many digits where |tau| is large.
        """
        with mpmath.workdps(self._work_dps):
            t = mpmath.mpf(t)
            self._check_time(t)
            return self._segment(t).basis(t)

    def forcing_integrals(self, t) -> tuple:
        """J1(t), J2(t) = integral over [0, t] of e^{As/2} y_i(tau(s)) ds (Weber segment).

        Exposed to check the quadrature against other routes (the paper's
        Fourier-Bessel series): x_p = (f/sqrt|alpha|) (x2 J1 - x1 J2).
        """
        with mpmath.workdps(self._work_dps):
            t = mpmath.mpf(t)
            self._check_time(t)
            if self._weber is None or self._segment(t) is not self._weber:
                raise ValueError(f't = {t} s is not in a Weber (alpha != 0) segment')
            return self._weber.forcing_integrals(t)


def closed_form(params: RigParams, t, method: str = 'mpmath'):
    """x(t) (m) and x'(t) (m/s) as float arrays shaped like t (s, any order, >= 0).

    method: 'mpmath' (default: ClosedFormSolution, 40 digits, the reference), 'auto'
    (double precision where a per-point estimate certifies FAST_RTOL = 1e-10 relative to
    the state size, mpmath elsewhere; see closed_form_fast) or 'fast' (double only, no
    check: may be wrong where the estimate would have fallen back).
    """
    if method != 'mpmath':
        if method not in FAST_METHODS:
            raise ValueError(f'method = {method!r}: expected one of {FAST_METHODS}')
        from .closed_form_fast import closed_form_fast  # scipy.special only when asked for
        result = closed_form_fast(params, t, fallback=method == 'auto')
        return result.x, result.xdot
    times = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(times)) or np.any(times < 0):
        raise ValueError('times must be finite and >= 0 s')
    solution = ClosedFormSolution(params)
    states = solution.states(times.ravel().tolist())
    x = np.array([float(s[0]) for s in states], dtype=float).reshape(times.shape)
    xdot = np.array([float(s[1]) for s in states], dtype=float).reshape(times.shape)
    return x, xdot


FAST_METHODS = ('mpmath', 'auto', 'fast')
