"""`sweep`: the paper's summary table of transients I-V generalised into a map.

    sweep --k2 0:40:9 --q -0.2:0.2:9 --damping 0,0.5,1,2 -o sweep_out/
    sweep --scenario transient_iii --k2 20:40:5 --q -0.1 --damping 0:2:5 -o out/ --workers 2

For every point of a grid over (k2, q, damping) it runs
`simulate(params, t_end, dt)` and writes one row of `<out>/sweep.csv`: the
exit time from the rod, the peak |R_y|, and whether the point is oscillatory;
`<out>/sweep.png` draws the same as maps over (k2, q), one column per damping.

Grid syntax (each of --k2, --q, --damping): `start:stop:count` is `count`
evenly spaced values from start to stop, both included (numpy.linspace);
`a,b,c` is a list; a single number is one value. Values must increase and be
finite; they are rounded to 12 significant digits, so that 0 lands on 0.
A negative first value may follow the option (`--q -0.2:0.2:9`, joined into
`--q=-0.2:0.2:9` before argparse, which would take `-0.2:...` for an option).

Parameters. Every point is the base parameter set (`--scenario NAME`, else
config/rig.yaml) with k2 [N/m] and damping [N*s/m] replaced, and q [1/s]
turned into a brake torque at the base's J_z and omega0:
brake_torque = q * shaft_inertia * omega0, so RigParams.q equals q and
omega(t) = omega0 (1 - q t) (q > 0 brakes to a stop at t = 1/q, q < 0 drives,
q = 0 holds omega0). Everything else (mass, x0, v0, ...) is the base's.
The columns: brake_torque [N*m] as above; discriminant [1/s^2] and
oscillatory (1/0) below; x_sign_changes; t_exit [s], when |x| first reaches
half_length (empty: still on the rod at t_end); peak_abs_R_y [N] and
peak_abs_x [m], max |R_y| and max |x| over the run; t_stop [s], where the run
ended (t_exit, or t_end); error, empty unless the point failed.

Oscillatory. The paper calls a transient oscillatory when "the elastic
features are the prevailing ones" (c = omega0^2 - k2/m < 0, transients I, III,
V) and says that past A = 2 (where (A/2)^2 = k2/m - omega0^2 in its sample
data) "no oscillatory behavior occurs any more and the overdamping takes
place". Both are the sign of the discriminant of the x-equation
x'' + A x' + (k2/m - omega^2) x = 0 with omega frozen at its t = 0 value:

    discriminant = k2/m - omega0^2 - (A/2)^2    [1/s^2],  A = damping/m
    oscillatory  = discriminant > 0

Critical damping (= 0, transient V at A = 2) is not oscillatory (ERRATA #23).
It is a property of the parameters at t = 0, as the paper's table is: it does
not depend on x0, v0 or t_end. III counts as oscillatory, as the paper has it
("initially x oscillates"), though omega^2 passes k2/m later. What x did is in
the column x_sign_changes, the sign changes of x(t) before t_exit (or t_end).
By Sturm comparison they agree where the classification is clear-cut:
(A/2)^2 > k2/m means at most one sign change whatever omega(t) does, and for
q >= 0 a discriminant D > 0 means zeros at most pi/sqrt(D) apart
(test_sweep.py checks both). The discriminant is that of the paper's linear
x-equation: switches of a richer model in the base parameters do not enter it.

A point whose parameters RigParams refuses (k2 < 0, a brake torque out of
range, ...) or whose simulation fails is a row with the reason in `error`
and the results left empty; the sweep goes on.

Parallel runs. `run_sweep()` splits the points into contiguous chunks (about
four per worker, so each task runs many simulations: a point takes ~2 ms at
t_end = 10 s, dt = 1 ms) and calls `executor.map(task, chunks)` with one
picklable task. By default that is a concurrent.futures.ProcessPoolExecutor;
workers=1 runs in this process. Any object with `map(fn, iterable)` that
returns the results in order will do, so the same grid runs on a cluster
(blade_osc must be importable on the workers; neither package is a dependency):

    from dask.distributed import Client
    client = Client('scheduler:8786')
    results = run_sweep(grid, base, t_end=10.0, executor=client.get_executor(),
                        chunk_size=50)

    from ray.util.multiprocessing import Pool    # ray.init() or RAY_ADDRESS
    results = run_sweep(grid, base, t_end=10.0, executor=Pool(), chunk_size=50)
"""
from __future__ import annotations

import argparse
import csv
import functools
import math
import os
import re
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, fields
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use('Agg')  # files only: no display, and the same output everywhere

from matplotlib import patheffects  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from .params import RigParams  # noqa: E402
from .plot import positive  # noqa: E402
from .scenarios import config_dir, load_scenario, read_ros_parameters, scenario_names  # noqa: E402
from .simulate import simulate, span_problem  # noqa: E402

CHUNKS_PER_WORKER = 4  # enough to even out the load, few enough to keep overhead small


def parse_axis(text: str) -> tuple[float, ...]:
    """`start:stop:count`, `a,b,c` or one number; ValueError says what is wrong."""
    hint = 'expected start:stop:count (e.g. 0:40:9), a list a,b,c, or one number'
    text = text.strip()
    if ':' in text:
        parts = text.split(':')
        if len(parts) != 3:
            raise ValueError(f'{text!r}: {hint}')
        start, stop = (_number(part, text) for part in parts[:2])
        try:
            count = int(parts[2])
        except ValueError:
            raise ValueError(f'{text!r}: count {parts[2]!r} must be a whole number') from None
        if count < 2:
            raise ValueError(f'{text!r}: count must be >= 2 (one value: give the number alone)')
        if not start < stop:
            raise ValueError(f'{text!r}: start must be less than stop')
        values = np.linspace(start, stop, count)
    else:
        values = [_number(part, text) for part in text.split(',')]
    values = tuple(float(f'{value:.12g}') for value in values)
    if any(b <= a for a, b in zip(values, values[1:])):
        raise ValueError(f'{text!r}: values must increase (and not repeat)')
    return values


def _number(part: str, text: str) -> float:
    try:
        value = float(part)
    except ValueError:
        raise ValueError(f'{text!r}: {part.strip()!r} is not a number') from None
    if not math.isfinite(value):
        raise ValueError(f'{text!r}: {part.strip()!r} is not finite')
    return value


@dataclass(frozen=True)
class SweepGrid:
    k2: tuple[float, ...]  # N/m
    q: tuple[float, ...]  # 1/s
    damping: tuple[float, ...]  # N*s/m

    def __post_init__(self):
        for name in ('k2', 'q', 'damping'):
            values = tuple(float(value) for value in getattr(self, name))
            if not values or not all(map(math.isfinite, values)):
                raise ValueError(f'{name} = {values}: needs one or more finite values')
            if any(b <= a for a, b in zip(values, values[1:])):
                raise ValueError(f'{name} = {values}: values must increase (and not repeat)')
            object.__setattr__(self, name, values)

    def points(self) -> list[tuple[float, float, float]]:
        """(k2, q, damping) for every point: k2 fastest, damping slowest."""
        return [(k2, q, damping) for damping in self.damping for q in self.q for k2 in self.k2]


@dataclass(frozen=True)
class PointResult:
    k2: float  # N/m
    q: float  # 1/s
    damping: float  # N*s/m
    brake_torque: float | None = None  # N*m
    discriminant: float | None = None  # 1/s^2
    oscillatory: bool | None = None
    x_sign_changes: int | None = None
    t_exit: float | None = None  # s; None: still on the rod at t_end
    peak_abs_R_y: float | None = None  # N
    peak_abs_x: float | None = None  # m
    t_stop: float | None = None  # s: t_exit, or t_end (simulate() ends there)
    error: str = ''


# CSV header: each PointResult field with its unit.
UNITS = {'k2': 'N/m', 'q': '1/s', 'damping': 'N*s/m', 'brake_torque': 'N*m',
         'discriminant': '1/s^2', 't_exit': 's', 'peak_abs_R_y': 'N', 'peak_abs_x': 'm',
         't_stop': 's'}
COLUMNS = [f.name for f in fields(PointResult)]
HEADER = [f'{name} [{UNITS[name]}]' if name in UNITS else name for name in COLUMNS]


def point_params(base: RigParams, k2: float, q: float, damping: float) -> RigParams:
    """The base with k2, damping and q (as brake_torque = q J_z omega0) replaced."""
    if base.omega0 == 0.0:
        raise ValueError('omega0 = 0: q = M_f/(J_z omega0) cannot set a brake torque')
    return base.replace(k2=k2, damping=damping,
                        brake_torque=q * base.shaft_inertia * base.omega0)


def discriminant(params: RigParams) -> float:
    """k2/m - omega0^2 - (A/2)^2, 1/s^2: > 0 means oscillatory (see the module doc)."""
    return params.k2 / params.mass - params.omega0 ** 2 - (params.damping_rate / 2.0) ** 2


def sign_changes(x: np.ndarray) -> int:
    """How often x changes sign; samples exactly at 0 (x0 = 0) are skipped."""
    signs = np.sign(x[x != 0.0])
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


def run_point(base: RigParams, t_end: float, dt: float,
              point: tuple[float, float, float]) -> PointResult:
    k2, q, damping = point
    brake_torque = q * base.shaft_inertia * base.omega0
    try:
        params = point_params(base, k2, q, damping)
    except ValueError as error:
        return PointResult(k2, q, damping, brake_torque, error=f'invalid parameters: {error}')
    d = discriminant(params)
    try:
        trajectory = simulate(params, t_end, dt)
    except Exception as error:  # a failed point is a row, not the end of the sweep
        return PointResult(k2, q, damping, brake_torque, d, d > 0.0,
                           error=f'simulation failed: {type(error).__name__}: {error}')
    summary = trajectory.summary()
    t_exit = None if trajectory.t_exit is None else float(trajectory.t_exit)
    return PointResult(k2, q, damping, brake_torque, d, d > 0.0, sign_changes(trajectory.x),
                       t_exit, summary['max_abs_R_y'], summary['max_abs_x'], summary['t_end'])


def run_chunk(base: RigParams, t_end: float, dt: float,
              points: list[tuple[float, float, float]]) -> list[PointResult]:
    """One task: module level, so that it pickles for other processes and hosts."""
    return [run_point(base, t_end, dt, point) for point in points]


def run_problem(t_end: float, dt: float, workers: int | None = None) -> str | None:
    """Why run_sweep would refuse these arguments, or None."""
    problem = span_problem(t_end, dt)
    if problem:
        return problem
    if workers is not None and workers < 1:
        return f'workers = {workers}: must be >= 1'
    return None


def run_sweep(grid: SweepGrid, base_params: RigParams, t_end: float, dt: float = 1e-3,
              executor=None, workers: int | None = None,
              chunk_size: int | None = None) -> list[PointResult]:
    """One PointResult per grid.points(), in that order.

    executor: anything with map(fn, iterable) returning results in order
    (concurrent.futures executors, dask's client.get_executor(), ray's or
    multiprocessing's Pool); None: a ProcessPoolExecutor of `workers`
    processes (default os.cpu_count()), or this process if workers == 1.
    chunk_size: points per task; default about CHUNKS_PER_WORKER tasks per
    worker (`workers`, else os.cpu_count(), also with an executor)."""
    # Checked here: a bad t_end is the caller's mistake, not one per point.
    problem = run_problem(t_end, dt, workers)
    if problem:
        raise ValueError(problem)
    points = grid.points()
    if chunk_size is None:
        share = CHUNKS_PER_WORKER * (workers or os.cpu_count() or 1)
        chunk_size = math.ceil(len(points) / share)
    if chunk_size < 1:
        raise ValueError(f'chunk_size = {chunk_size}: must be >= 1')
    chunks = [points[i:i + chunk_size] for i in range(0, len(points), chunk_size)]
    task = functools.partial(run_chunk, base_params, t_end, dt)
    if executor is not None:
        done = executor.map(task, chunks)
    elif workers == 1:
        done = map(task, chunks)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            done = list(pool.map(task, chunks))
    return [result for chunk in done for result in chunk]


def _cell(value) -> str:
    if value is None:
        return ''
    if isinstance(value, bool):
        return '1' if value else '0'
    if isinstance(value, float):
        return repr(float(value))  # in full: the CSV reads back to the same numbers
    return str(value)


def write_csv(results: list[PointResult], path: Path | str) -> None:
    with open(path, 'w', newline='', encoding='utf-8') as stream:
        writer = csv.writer(stream)
        writer.writerow(HEADER)
        for result in results:
            writer.writerow([_cell(getattr(result, name)) for name in COLUMNS])


def _edges(values: tuple[float, ...]) -> np.ndarray:
    """Cell edges halfway between grid values (one value: a cell of width 1)."""
    v = np.asarray(values)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    middle = 0.5 * (v[1:] + v[:-1])
    return np.concatenate(([2 * v[0] - middle[0]], middle, [2 * v[-1] - middle[-1]]))


# Markers that read on both ends of the colour maps.
OSCILLATORY = dict(linestyle='none', marker='o', markersize=4, markerfacecolor='white',
                   markeredgecolor='black')
NOT_OSCILLATORY = dict(linestyle='none', marker='o', markersize=2.5, markerfacecolor='black',
                       markeredgecolor='white', markeredgewidth=0.5)
FAILED = dict(linestyle='none', marker='x', markersize=6, color='red')
OUTLINE = [patheffects.withStroke(linewidth=2.5, foreground='white')]
CRITICAL = dict(color='black', linestyle='--', linewidth=1.0, path_effects=OUTLINE)
LIMIT_COLOUR = 'tab:cyan'
NO_DATA = '0.85'  # no exit (top row) or a failed point


def paper_transients(base: RigParams) -> dict[str, tuple[float, float]]:
    """Transients I-V as (k2, q), for those that differ from `base` only in
    k2, damping and brake torque: the ones that lie on this map."""
    found = {}
    for name in scenario_names():
        if name.startswith('transient_'):
            params = load_scenario(name).params
            same = params.replace(k2=base.k2, damping=base.damping,
                                  brake_torque=base.brake_torque)
            if same == base:
                found[name.removeprefix('transient_').upper()] = (params.k2, params.q)
    return found


def _masked(cells: list[list[PointResult]], name: str) -> np.ma.MaskedArray:
    """Field `name` of a q-by-k2 table of results; None (no exit, failed) masked."""
    return np.ma.masked_invalid(np.array(
        [[np.nan if getattr(c, name) is None else getattr(c, name) for c in row]
         for row in cells], dtype=float))


def figure(results: list[PointResult], grid: SweepGrid, base: RigParams, t_end: float,
           title: str, ry_limit: float) -> Figure:
    """Per damping value (columns): t_exit (top) and peak |R_y| (bottom) over
    (k2, q), each point marked oscillatory or not; red x: failed points."""
    by_point = {(r.k2, r.q, r.damping): r for r in results}
    k2_edges, q_edges = _edges(grid.k2), _edges(grid.q)
    k2_mesh, q_mesh = np.meshgrid(grid.k2, grid.q)
    columns = len(grid.damping)
    transients = paper_transients(base)
    fig = Figure(figsize=(3.4 * columns + 1.2, 6.8), dpi=100, layout='constrained')
    axes = fig.subplots(2, columns, squeeze=False, sharex=True, sharey=True)
    peaks = [r.peak_abs_R_y for r in results if r.peak_abs_R_y is not None]
    peak_range = (min(peaks), max(peaks)) if peaks else (0.0, 1.0)
    exit_map = matplotlib.colormaps['viridis'].with_extremes(bad=NO_DATA)
    peak_map = matplotlib.colormaps['magma_r'].with_extremes(bad=NO_DATA)
    for column, damping in enumerate(grid.damping):
        cells = [[by_point[(k2, q, damping)] for k2 in grid.k2] for q in grid.q]
        oscillatory = np.array([[c.oscillatory is True for c in row] for row in cells])
        steady = np.array([[c.oscillatory is False for c in row] for row in cells])
        failed = np.array([[bool(c.error) for c in row] for row in cells])
        top, bottom = axes[0, column], axes[1, column]
        exits = top.pcolormesh(k2_edges, q_edges, _masked(cells, 't_exit'), cmap=exit_map,
                               vmin=0.0, vmax=t_end)
        peak = _masked(cells, 'peak_abs_R_y')
        ry = bottom.pcolormesh(k2_edges, q_edges, peak, cmap=peak_map,
                               vmin=peak_range[0], vmax=peak_range[1])
        # A contour needs a 2-D grid and the limit inside the data.
        if min(peak.shape) >= 2 and peak.count() and peak.min() < ry_limit < peak.max():
            bottom.contour(k2_mesh, q_mesh, peak, levels=[ry_limit], colors=LIMIT_COLOUR,
                           linewidths=1.5)
        # k2 where the discriminant crosses 0: m (omega0^2 + (A/2)^2), the same for all q.
        k2_critical = base.mass * (base.omega0 ** 2 + (damping / base.mass / 2.0) ** 2)
        for ax in (top, bottom):
            ax.plot(k2_mesh[oscillatory], q_mesh[oscillatory], **OSCILLATORY)
            ax.plot(k2_mesh[steady], q_mesh[steady], **NOT_OSCILLATORY)
            ax.plot(k2_mesh[failed], q_mesh[failed], **FAILED)
            if k2_edges[0] < k2_critical < k2_edges[-1]:
                ax.axvline(k2_critical, **CRITICAL)
            for label, (k2, q) in transients.items():
                if k2_edges[0] < k2 < k2_edges[-1] and q_edges[0] < q < q_edges[-1]:
                    ax.annotate(label, (k2, q), xytext=(0, 4), textcoords='offset points',
                                ha='center', va='bottom', fontsize=8, fontweight='bold',
                                path_effects=OUTLINE)
        top.set_title(f'damping {damping:g} N*s/m (A = {damping / base.mass:g} 1/s)',
                      fontsize=9)
        bottom.set_xlabel('k2 [N/m]')
    axes[0, 0].set_ylabel('t_exit: q [1/s]')
    axes[1, 0].set_ylabel('peak |R_y|: q [1/s]')
    fig.colorbar(exits, ax=axes[0, :], label='t_exit, leaves the rod [s]', shrink=0.9)
    fig.colorbar(ry, ax=axes[1, :], label='peak |R_y| [N]', shrink=0.9)
    legend = [Line2D([], [], label='oscillatory (discriminant > 0)', **OSCILLATORY),
              Line2D([], [], label='not oscillatory', **NOT_OSCILLATORY),
              Line2D([], [], label='discriminant = 0', **CRITICAL),
              Patch(facecolor=NO_DATA, label='no exit by t_end'),
              Line2D([], [], label='failed point', **FAILED),
              Line2D([], [], color=LIMIT_COLOUR, label=f'|R_y| = ry_limit = {ry_limit:g} N')]
    if transients:
        legend.append(Patch(facecolor='none', edgecolor='none',
                            label=f'{", ".join(transients)}: the paper\'s transients'))
    fig.legend(handles=legend, loc='outside lower center', ncols=len(legend), fontsize=8)
    fig.suptitle(title, fontsize=10)
    return fig


def base_parameters(scenario: str | None) -> tuple[RigParams, float, str]:
    """RigParams, the default t_end [s] and a description: a scenario, else config/rig.yaml."""
    if scenario:
        loaded = load_scenario(scenario)
        return loaded.params, loaded.duration, scenario
    defaults = read_ros_parameters(config_dir() / 'rig.yaml')
    rig = {f.name for f in fields(RigParams)}  # rig.yaml also holds the nodes' settings
    return RigParams(**{k: v for k, v in defaults.items() if k in rig}), 10.0, 'rig.yaml'


def _axis(text: str) -> tuple[float, ...]:
    try:
        return parse_axis(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


GRID_OPTIONS = ('--k2', '--q', '--damping')
NEGATIVE_VALUE = re.compile(r'-[0-9.][0-9.eE+\-:,]*')


def _join_negative_values(argv: list[str]) -> list[str]:
    """`--q -0.2:0.2:9` as `--q=-0.2:0.2:9`: argparse reads a value that starts
    with '-' as an option unless it is a plain number."""
    joined: list[str] = []
    for token in argv:
        if joined and joined[-1] in GRID_OPTIONS and NEGATIVE_VALUE.fullmatch(token):
            joined[-1] = f'{joined[-1]}={token}'
        else:
            joined.append(token)
    return joined


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog='sweep', description='simulate() over a grid of (k2, q, damping); writes '
        '<out>/sweep.csv and <out>/sweep.png (t_exit, peak |R_y|, oscillatory or not).',
        epilog='Grid values: start:stop:count (ends included), a,b,c, or one number, '
        'increasing; a negative start is fine (--q -0.2:0.2:9).')
    parser.add_argument('--k2', type=_axis, default=parse_axis('0:40:9'),
                        help='spring k2 values, N/m (default 0:40:9)')
    parser.add_argument('--q', type=_axis, default=parse_axis('-0.2:0.2:9'),
                        help='q = brake_torque/(J_z omega0) values, 1/s; > 0 brakes, < 0 '
                        'drives (default -0.2:0.2:9)')
    parser.add_argument('--damping', type=_axis, default=parse_axis('0,0.5,1,2'),
                        help='damper values, N*s/m (default 0,0.5,1,2)')
    parser.add_argument('--scenario', choices=scenario_names(),
                        help='base parameters (default: config/rig.yaml)')
    parser.add_argument('--t-end', type=float, help='simulated span per point, s (default: '
                        'the scenario\'s duration, 10 s for rig.yaml)')
    parser.add_argument('--dt', type=float, default=1e-3, help='RK4 step, s (default 1e-3)')
    parser.add_argument('--workers', type=int, help='processes (default: all cores; 1: no '
                        'pool)')
    parser.add_argument('--chunk-size', type=int, help='points per task (default: about '
                        f'{CHUNKS_PER_WORKER} tasks per worker)')
    parser.add_argument('--ry-limit', type=positive, help='|R_y| contour drawn, N (default: '
                        'ry_limit of config/rig.yaml)')
    parser.add_argument('-o', '--output', required=True, type=Path,
                        help='directory for sweep.csv and sweep.png (created)')
    options = parser.parse_args(_join_negative_values(sys.argv[1:] if argv is None else argv))
    grid = SweepGrid(options.k2, options.q, options.damping)
    base, duration, source = base_parameters(options.scenario)
    t_end = duration if options.t_end is None else options.t_end
    ry_limit = options.ry_limit
    if ry_limit is None:
        ry_limit = float(read_ros_parameters(config_dir() / 'rig.yaml')['ry_limit'])
    problem = run_problem(t_end, options.dt, options.workers)
    if problem:  # before -o is created
        parser.error(problem)
    try:
        options.output.mkdir(parents=True, exist_ok=True)  # before the work, not after
    except OSError as error:
        parser.error(f'-o {options.output}: {error}')
    start = time.monotonic()
    try:
        results = run_sweep(grid, base, t_end, options.dt, workers=options.workers,
                            chunk_size=options.chunk_size)
    except ValueError as error:
        parser.error(str(error))
    seconds = time.monotonic() - start
    csv_path, png_path = options.output / 'sweep.csv', options.output / 'sweep.png'
    write_csv(results, csv_path)
    title = (f'base {source}: m = {base.mass:g} kg, omega0 = {base.omega0:g} rad/s, '
             f'J_z = {base.shaft_inertia:g} kg m^2, x0 = {base.x0:g} m, v0 = {base.v0:g} m/s; '
             f't_end = {t_end:g} s, dt = {options.dt:g} s')
    figure(results, grid, base, t_end, title, ry_limit).savefig(png_path, format='png')
    failed = sum(bool(r.error) for r in results)
    print(f'sweep: {len(results)} points ({failed} failed) in {seconds:.1f} s')
    print(f'sweep: wrote {csv_path}')
    print(f'sweep: wrote {png_path}')


if __name__ == '__main__':
    main()
