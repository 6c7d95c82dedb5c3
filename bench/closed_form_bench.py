"""Closed form: the fast double-precision path (scipy.special, closed_form_fast /
method='auto') against the mpmath reference (closed_form's default).

    run(short=False) -> dict          (bench/run.py calls this)
    python bench/closed_form_bench.py [--short]   (prints the dict as JSON)

For every scenario (transients I-V, forced) x damping {0, 0.5, 1, 2} on the paper's span
(101 output times, 61 for the forced case; short: damping 1 only, 21 forced times), both
paths evaluate the same grid, interleaved so that both see the same machine load:
  * time per point: mpmath one call per repeat, fast every call of each repeat's burst;
    min / median / max over them;
  * ratio = median mpmath time / median fast time (per case); 'speedup' is the ratio of
    the summed medians over all cases, i.e. of the mean time per point over the scenario
    set, and 'speedup_min' the worst case;
  * max relative error of the fast path against mpmath (relative to max|x| and to
    max|x'| over the span, and pointwise where |x| >= 1e-3 of the state size);
  * fraction of points that fell back to mpmath, and the largest error estimate of the
    points that did not.
Full mode adds hard cases (where the automatic choice falls back, with the error pure
double precision would have had) and a dense grid (1001 points). A benchmark, not a
test: it measures and returns figures, and never fails on a slow machine.
"""
from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from blade_osc.closed_form import closed_form  # noqa: E402
from blade_osc.closed_form_fast import FAST_RTOL, closed_form_fast  # noqa: E402
from blade_osc.params import RigParams  # noqa: E402
from blade_osc.scenarios import load_scenario  # noqa: E402

SCENARIOS = ['transient_i', 'transient_ii', 'transient_iii', 'transient_iv', 'transient_v',
             'forced']
DAMPINGS = [0.0, 0.5, 1.0, 2.0]
HARD_CASES = {
    'large-tau-recessive (omega0 9, brake 0.3, damping 3)':
        (dict(omega0=9.0, brake_torque=0.3, damping=3.0), 35.0, 71),
    'driven-forced (brake -0.3, force -2)': (dict(brake_torque=-0.3, axial_force=-2.0), 6.0, 31),
    'weak-spring (k2 0.5, damping 0.5)': (dict(k2=0.5, damping=0.5), 10.0, 41),
    'q-small (brake 0.03: nu 162, tau0^2 300)': (dict(brake_torque=0.03), 20.0, 41),
    'nu = 16 (k2 9.9, damping 0)': (dict(k2=9.9, damping=0.0), 10.0, 41),
    'past the stop (forced, to 14 s)': (dict(axial_force=1.0), 14.0, 57),
    'near-critical constant omega (A = 2(1 + 1e-10), forced)':
        (dict(brake_torque=0.0, damping=2.0 * (1 + 1e-10), x0=0.5, axial_force=1.0), 10.0, 41),
}


def spread(values) -> dict:
    values = list(values)
    return {'min': min(values), 'median': statistics.median(values), 'max': max(values)}


def rate(p: RigParams) -> float:
    return math.sqrt(p.k2 / p.mass + p.omega0 ** 2 + abs(p.angular_accel)
                     + p.damping_rate ** 2) or 1.0


def accuracy(p, x, v, x_ref, v_ref) -> dict:
    size = np.maximum(np.abs(x_ref), np.abs(v_ref) / rate(p))
    span = max(float(np.max(np.abs(x - x_ref)) / np.max(np.abs(x_ref))),
               float(np.max(np.abs(v - v_ref)) / np.max(np.abs(v_ref))))
    away = np.abs(x_ref) >= 1e-3 * size
    pointwise = float(np.max(np.abs(x - x_ref)[away] / np.abs(x_ref[away]))) if away.any() else 0.0
    return {'max_rel_error': span, 'max_pointwise_rel_error': pointwise}


def measure(p: RigParams, t: np.ndarray, repeats: int, burst: int) -> dict:
    """Interleaved timings and the accuracy of the fast path on one grid."""
    n = t.size
    closed_form_fast(p, t)  # first call: imports, table set-up
    mp_times, fast_times = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        x_ref, v_ref = closed_form(p, t)
        mp_times.append((time.perf_counter() - start) / n)
        for _ in range(burst):
            start = time.perf_counter()
            result = closed_form_fast(p, t)
            fast_times.append((time.perf_counter() - start) / n)
    pure = closed_form_fast(p, t, fallback=False)
    certified = ~result.fell_back
    figures = {
        'points': n,
        'mpmath_s_per_point': spread(mp_times),
        'fast_s_per_point': spread(fast_times),
        'ratio': statistics.median(mp_times) / statistics.median(fast_times),
        'fallback_fraction': result.fallback_fraction,
        'max_error_estimate_certified': (float(np.max(result.error_estimate[certified]))
                                         if certified.any() else None),
    }
    figures.update(accuracy(p, result.x, result.xdot, x_ref, v_ref))
    figures['pure_double_max_rel_error'] = accuracy(p, pure.x, pure.xdot, x_ref, v_ref)[
        'max_rel_error']
    return figures


def run(short: bool = False) -> dict:
    started = time.perf_counter()
    dampings = [1.0] if short else DAMPINGS
    repeats, burst = (1, 5) if short else (3, 10)
    cases = []
    for name in SCENARIOS:
        for damping in dampings:
            scenario = load_scenario(name, damping=damping)
            points = (21 if short else 61) if name == 'forced' else 101
            t = np.linspace(0.0, scenario.duration, points)
            figures = measure(scenario.params, t, 2 if name == 'forced' and not short
                              else repeats, burst)
            cases.append({'scenario': name, 'damping': damping, **figures})
    mp_total = sum(c['mpmath_s_per_point']['median'] * c['points'] for c in cases)
    fast_total = sum(c['fast_s_per_point']['median'] * c['points'] for c in cases)
    worst = min(cases, key=lambda c: c['ratio'])
    total_points = sum(c['points'] for c in cases)
    results = {
        'short': short,
        'rtol': FAST_RTOL,
        'speedup': mp_total / fast_total,
        'speedup_min': worst['ratio'],
        'speedup_min_case': f"{worst['scenario']} damping {worst['damping']}",
        'mpmath_s_per_point_mean': mp_total / total_points,
        'fast_s_per_point_mean': fast_total / total_points,
        'max_rel_error': max(c['max_rel_error'] for c in cases),
        'max_pointwise_rel_error': max(c['max_pointwise_rel_error'] for c in cases),
        'fallback_fraction': sum(c['fallback_fraction'] * c['points'] for c in cases)
        / total_points,
        'cases': cases,
    }
    if not short:
        hard = []
        for label, (changes, t_end, points) in HARD_CASES.items():
            p = RigParams(**changes)
            figures = measure(p, np.linspace(0.0, t_end, points), 1, 3)
            hard.append({'case': label, **figures})
        results['hard_cases'] = hard
        dense = []
        for name in ('transient_i', 'transient_iii', 'forced'):
            scenario = load_scenario(name)
            figures = measure(scenario.params, np.linspace(0.0, scenario.duration, 1001), 1, 5)
            dense.append({'scenario': name, 'damping': scenario.params.damping, **figures})
        results['dense_grid'] = dense
    results['seconds'] = time.perf_counter() - started
    return results


if __name__ == '__main__':
    import json
    print(json.dumps(run(short='--short' in sys.argv), indent=1, default=float))
