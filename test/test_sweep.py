"""`sweep`: grid syntax, rows that are simulate()'s numbers, the same rows from
any executor, the oscillatory classification against Sturm's bounds on the
sign changes of x, failed points as rows, and the CSV, PNG and console script."""
from __future__ import annotations

import csv
import math
import struct
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from multiprocessing.pool import ThreadPool

import numpy as np
import pytest

from blade_osc import sweep
from blade_osc.scenarios import load_scenario
from blade_osc.simulate import simulate
from blade_osc.sweep import PointResult, SweepGrid, parse_axis, run_sweep

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
T_END = 2.0  # s: short runs keep the file fast
DT = 1e-3  # s
SMALL = SweepGrid(k2=(0.0, 10.0, 30.0), q=(-0.1, 0.0, 0.1), damping=(0.5, 2.0))


@pytest.fixture(scope='module')
def base():
    return load_scenario('transient_i').params


@pytest.fixture(scope='module')
def serial(base):
    return run_sweep(SMALL, base, T_END, DT, workers=1)


# --------------------------------------------------------------------------
# Grid syntax

@pytest.mark.parametrize('text, values', [
    ('0:40:9', (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0)),
    ('-0.2:0.2:5', (-0.2, -0.1, 0.0, 0.1, 0.2)),  # 0 exactly, not 2.8e-17
    ('0.01:0.2:2', (0.01, 0.2)),
    ('0,0.5,1,2', (0.0, 0.5, 1.0, 2.0)),
    (' 3 ', (3.0,)),
    ('-1e-1', (-0.1,)),
])
def test_parse_axis(text, values):
    assert parse_axis(text) == values


@pytest.mark.parametrize('text, match', [
    ('0:1', 'expected start:stop:count'),
    ('0:1:2:3', 'expected start:stop:count'),
    ('0:1:1', 'count must be >= 2'),
    ('0:1:2.5', "count '2.5' must be a whole number"),
    ('0:1:x', "count 'x' must be a whole number"),
    ('1:0:3', 'start must be less than stop'),
    ('a:1:3', "'a' is not a number"),
    ('inf:1:3', "'inf' is not finite"),
    ('1,nan', "'nan' is not finite"),
    ('1,,2', "'' is not a number"),
    ('', "'' is not a number"),
    ('2,1', 'values must increase'),
    ('1,1', 'values must increase'),
])
def test_parse_axis_raises_on_bad_text(text, match):
    with pytest.raises(ValueError, match=match):
        parse_axis(text)


@pytest.mark.parametrize('args, reason', [
    (['--k2', '40:0:9'], "argument --k2: '40:0:9': start must be less than stop"),
    (['--ry-limit', 'nan'], 'argument --ry-limit: nan: must be a finite number > 0'),
])
def test_cli_refuses_bad_arguments_with_the_reason(args, reason, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        sweep.main([*args, '-o', str(tmp_path)])
    assert exit_.value.code == 2
    assert reason in capsys.readouterr().err
    assert not (tmp_path / 'sweep.csv').exists()


@pytest.mark.parametrize('args, reason', [
    (['--t-end', '-1'], 't_end = -1.0 s: must be a finite number > 0'),
    (['--dt', '0'], 'dt = 0.0 s: must be a finite number in (0, t_end]'),
    (['--workers', '0'], 'workers = 0: must be >= 1'),
])
def test_cli_refuses_a_bad_run_before_it_creates_the_output(args, reason, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        sweep.main([*args, '--k2', '10', '--q', '0.1', '--damping', '1',
                    '-o', str(tmp_path / 'out')])
    assert exit_.value.code == 2 and reason in capsys.readouterr().err
    assert not (tmp_path / 'out').exists()  # before, an empty directory was left behind


@pytest.mark.parametrize('axes, match', [
    (((), (0.1,), (1.0,)), 'k2 = \\(\\): needs one or more finite values'),
    (((1.0,), (0.1, math.nan), (1.0,)), 'q = .*needs one or more finite values'),
    (((1.0,), (0.1,), (2.0, 1.0)), 'damping = .*values must increase'),
    (((1.0, 1.0), (0.1,), (1.0,)), 'k2 = .*values must increase \\(and not repeat\\)'),
])
def test_grid_raises_on_bad_axes(axes, match):
    with pytest.raises(ValueError, match=match):
        SweepGrid(*axes)


def test_cli_takes_a_negative_start_after_a_space():
    assert sweep._join_negative_values(['--q', '-0.2:0.2:9', '--k2', '-1,2', '-o', 'x']) == \
        ['--q=-0.2:0.2:9', '--k2=-1,2', '-o', 'x']
    assert sweep._join_negative_values(['--q', '--k2', '1']) == ['--q', '--k2', '1']
    assert sweep._join_negative_values(['--q', '-.5:.5:3']) == ['--q=-.5:.5:3']


def test_grid_points_cover_the_product_damping_slowest():
    points = SMALL.points()
    assert len(points) == len(set(points)) == 3 * 3 * 2
    assert points[:3] == [(0.0, -0.1, 0.5), (10.0, -0.1, 0.5), (30.0, -0.1, 0.5)]
    assert points[-1] == (30.0, 0.1, 2.0)


# --------------------------------------------------------------------------
# The rows are simulate()'s numbers

def sign_changes_of(x: np.ndarray) -> int:
    """Written apart from sweep.sign_changes: products of neighbours, zeros dropped."""
    nonzero = x[x != 0.0]
    return int(np.sum(nonzero[1:] * nonzero[:-1] < 0.0))


def test_rows_agree_with_simulate(base, serial):
    assert [(r.k2, r.q, r.damping) for r in serial] == SMALL.points()
    exits = 0
    for row in serial:
        # The documented mapping: brake_torque = q J_z omega0 at the base's J_z and omega0.
        params = base.replace(k2=row.k2, damping=row.damping,
                              brake_torque=row.q * base.shaft_inertia * base.omega0)
        assert params.q == pytest.approx(row.q, abs=1e-15)
        trajectory = simulate(params, T_END, DT)
        assert row.error == ''
        assert row.brake_torque == params.brake_torque
        assert row.t_exit == trajectory.t_exit
        assert row.peak_abs_R_y == float(np.max(np.abs(trajectory.R_y)))
        assert row.peak_abs_x == float(np.max(np.abs(trajectory.x)))
        assert row.t_stop == float(trajectory.t[-1])
        assert row.x_sign_changes == sign_changes_of(trajectory.x)
        expected = row.k2 / base.mass - base.omega0 ** 2 - (row.damping / base.mass / 2) ** 2
        assert row.discriminant == pytest.approx(expected, rel=1e-14, abs=1e-14)
        assert row.oscillatory == (expected > 0.0)
        exits += row.t_exit is not None
    assert 0 < exits < len(serial), 'the grid should hold points that leave the rod and not'


def test_process_pool_gives_the_serial_rows(base, serial):
    assert run_sweep(SMALL, base, T_END, DT, workers=2, chunk_size=4) == serial
    assert run_sweep(SMALL, base, T_END, DT, workers=2) == serial


class RecordingExecutor:
    """Any object with map(fn, iterable) will do; this one counts what it runs."""

    def __init__(self, inner):
        self.inner = inner
        self.tasks = 0

    def map(self, fn, iterable):
        chunks = list(iterable)
        self.tasks += len(chunks)
        return self.inner.map(fn, chunks)


def test_a_given_executor_runs_the_chunks(base, serial):
    with ThreadPoolExecutor(max_workers=2) as threads:
        recording = RecordingExecutor(threads)
        assert run_sweep(SMALL, base, T_END, DT, executor=recording, chunk_size=5) == serial
    assert recording.tasks == math.ceil(18 / 5)
    # The multiprocessing.Pool API (as ray.util.multiprocessing.Pool has it) too.
    with ThreadPool(2) as pool:
        assert run_sweep(SMALL, base, T_END, DT, executor=pool, chunk_size=7) == serial


@pytest.mark.parametrize('changes, match', [
    ({'t_end': 0.0}, 't_end = 0.0 s'), ({'dt': 3.0}, 'dt = 3.0 s'),
    ({'workers': 0}, 'workers = 0'), ({'chunk_size': 0}, 'chunk_size = 0'),
])
def test_run_sweep_raises_on_bad_arguments(base, changes, match):
    arguments = dict(t_end=T_END, dt=DT, workers=1) | changes
    with pytest.raises(ValueError, match=match):
        run_sweep(SMALL, base, **arguments)


# --------------------------------------------------------------------------
# Oscillatory or not

def test_oscillatory_against_sturm_bounds_on_sign_changes(base):
    """x'' + A x' + p(t) x = 0 with x = e^(-At/2) u gives u'' + (p - A^2/4) u = 0.
    (A/2)^2 > k2/m >= p(t): at most one zero, whatever omega(t) does. For
    q >= 0, p - A^2/4 >= discriminant D > 0 for all t >= 0, so zeros come at
    most pi/sqrt(D) apart: from x0 = 0, at least floor(T sqrt(D)/pi) in (0, T]."""
    t_end = 3.0
    overdamped = run_sweep(SweepGrid((0.0, 5.0, 10.0), (-0.1, 0.0, 0.1), (8.0,)), base,
                           t_end, DT, workers=1)
    for row in overdamped:
        assert (row.damping / base.mass / 2) ** 2 > row.k2 / base.mass
        assert row.oscillatory is False and row.x_sign_changes <= 1, row
    oscillating = run_sweep(SweepGrid((30.0, 40.0), (0.0, 0.1), (0.0, 0.5)), base,
                            t_end, DT, workers=1)
    for row in oscillating:
        assert row.t_exit is None and row.t_stop == pytest.approx(t_end)
        least = math.floor(row.t_stop * math.sqrt(row.discriminant) / math.pi)
        assert row.oscillatory is True and row.x_sign_changes >= least >= 4, row


@pytest.mark.parametrize('scenario, damping, oscillatory', [
    ('transient_i', 1.0, True),     # clear x oscillations
    ('transient_iii', 1.0, True),   # initially x oscillates, blows up later
    ('transient_iv', 1.0, False),   # x monotonic
    ('transient_v', 1.0, True),     # damped oscillations for 0 < A < 2
    ('transient_v', 2.0, False),    # A = 2: critically damped (ERRATA #23)
    ('forced', 2.5, False),         # "for A > 2 ... overdamping takes place"
])
def test_oscillatory_matches_the_papers_summary(scenario, damping, oscillatory):
    params = load_scenario(scenario).params
    row = sweep.run_point(params, 1.0, DT, (params.k2, params.q, damping))
    assert row.oscillatory is oscillatory


# --------------------------------------------------------------------------
# Points that fail are rows

def test_invalid_parameters_are_rows_with_the_reason(base):
    rows = run_sweep(SweepGrid((-1.0, 10.0), (0.1, 1e7), (1.0,)), base, 1.0, DT, workers=1)
    assert [(r.k2, r.q) for r in rows] == [(-1.0, 0.1), (10.0, 0.1), (-1.0, 1e7), (10.0, 1e7)]
    bad_k2, good, bad_both, bad_torque = rows
    assert good.error == '' and good.t_stop == pytest.approx(1.0)
    assert bad_k2.error.startswith('invalid parameters: k2 = -1.0 N/m')
    assert bad_torque.error.startswith('invalid parameters: brake_torque = 30000000.0 N*m')
    assert bad_both.error.startswith('invalid parameters:')
    for row in (bad_k2, bad_both, bad_torque):
        assert row.t_stop is None and row.oscillatory is None and row.peak_abs_R_y is None


def test_a_failed_simulation_is_a_row(base, monkeypatch):
    real = sweep.simulate

    def failing(params, t_end, dt):
        if params.k2 == 10.0:
            raise FloatingPointError('state diverged')
        return real(params, t_end, dt)
    monkeypatch.setattr(sweep, 'simulate', failing)
    rows = run_sweep(SweepGrid((0.0, 10.0), (0.1,), (1.0,)), base, 1.0, DT, workers=1)
    assert rows[0].error == '' and rows[0].t_stop is not None
    assert rows[1].error == 'simulation failed: FloatingPointError: state diverged'
    assert rows[1].oscillatory is True and rows[1].t_stop is None


def test_omega0_zero_leaves_q_undefined(base):
    rows = run_sweep(SweepGrid((10.0,), (0.1,), (1.0,)), base.replace(omega0=0.0), 1.0, DT,
                     workers=1)
    assert 'omega0 = 0' in rows[0].error


# --------------------------------------------------------------------------
# Files and the console script

def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, 'not a PNG'
    return struct.unpack('>II', data[16:24])


def read_rows(path) -> list[dict]:
    with open(path, newline='', encoding='utf-8') as stream:
        return list(csv.DictReader(stream))


def cell(text: str, field: str):
    if field == 'error':
        return text
    if text == '':
        return None
    if field == 'oscillatory':
        return {'1': True, '0': False}[text]
    return int(text) if field == 'x_sign_changes' else float(text)


def test_main_writes_csv_and_png(base, serial, tmp_path, capsys):
    out = tmp_path / 'nested' / 'out'
    sweep.main(['--k2', '0,10,30', '--q', '-0.1:0.1:3', '--damping', '0.5,2',
                '--scenario', 'transient_i', '--t-end', str(T_END), '--dt', str(DT),
                '--workers', '1', '-o', str(out)])
    printed = capsys.readouterr().out
    assert f'wrote {out / "sweep.csv"}' in printed and f'wrote {out / "sweep.png"}' in printed
    rows = read_rows(out / 'sweep.csv')
    assert list(rows[0]) == sweep.HEADER
    assert 'k2 [N/m]' in sweep.HEADER and 'peak_abs_R_y [N]' in sweep.HEADER
    read = [PointResult(**{name: cell(row[header], name)
                           for name, header in zip(sweep.COLUMNS, sweep.HEADER)})
            for row in rows]
    assert read == serial  # every number back exactly
    width, height = png_size(out / 'sweep.png')
    assert width > 600 and height > 400


def test_figure_marks_every_point(base, serial):
    fig = sweep.figure(serial, SMALL, base, T_END, 'test', ry_limit=10.0)
    panels = [ax for ax in fig.axes if ax.get_label() != '<colorbar>'][:4]
    oscillatory = sum(r.oscillatory for r in serial if r.damping == 0.5)
    for ax in panels[::2]:  # damping 0.5: both rows mark each point once
        marked = sum(len(line.get_xdata()) for line in ax.get_lines()
                     if line.get_linestyle() == 'None')
        assert marked == len(SMALL.k2) * len(SMALL.q)
        assert sum(len(line.get_xdata()) for line in ax.get_lines()
                   if line.get_markerfacecolor() == 'white') == oscillatory
    assert set(sweep.paper_transients(base)) == {'I', 'II', 'III', 'IV', 'V'}
    # Only a base that differs from them in k2, damping and brake torque alone has them on
    # its map: on another shaft speed their (k2, q) would be other rigs.
    assert sweep.paper_transients(base.replace(omega0=5.0)) == {}


def test_figure_draws_the_critical_k2_and_the_ry_limit_contour(base, serial):
    """The dashed line sits where the discriminant crosses 0, k2 = m (omega0^2 +
    (A/2)^2), per damping column; the contour where peak |R_y| = ry_limit."""
    grid = SweepGrid((0.0, 5.0, 10.0, 15.0), (0.05, 0.1, 0.15), (2.0,))
    results = sweep.run_sweep(grid, base, T_END, DT, workers=1)
    for r in results:
        assert (r.discriminant > 0) == (r.k2 > 10.0)  # A = 2: k2 = 9 + 1
    peaks = sorted(r.peak_abs_R_y for r in results)
    limit = (peaks[0] + peaks[-1]) / 2
    fig = sweep.figure(results, grid, base, T_END, 'test', ry_limit=limit)
    top, bottom = [ax for ax in fig.axes if ax.get_label() != '<colorbar>'][:2]
    for ax in (top, bottom):
        dashed = [line.get_xdata()[0] for line in ax.get_lines() if line.get_linestyle() == '--']
        assert dashed == [pytest.approx(base.mass * (base.omega0 ** 2 + 1.0))]
    contours = [c for c in bottom.collections if hasattr(c, 'levels')]
    assert [list(c.levels) for c in contours] == [[limit]]
    assert not [c for c in top.collections if hasattr(c, 'levels')]


def test_console_script_end_to_end(tmp_path):
    command = [sys.executable, '-m', 'blade_osc.sweep', '--k2', '0,20', '--q=-0.1,0.1',
               '--damping', '1', '--t-end', '1', '--dt', '1e-2', '--workers', '2',
               '-o', str(tmp_path)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert f'sweep: wrote {tmp_path / "sweep.csv"}' in result.stdout
    rows = read_rows(tmp_path / 'sweep.csv')
    assert [(float(r['k2 [N/m]']), float(r['q [1/s]'])) for r in rows] == [
        (0.0, -0.1), (20.0, -0.1), (0.0, 0.1), (20.0, 0.1)]
    assert all(r['error'] == '' for r in rows)
    png_size(tmp_path / 'sweep.png')
