"""`plot`: the figures draw what simulate(), the closed form and a bag hold,
and the PNG is a real image. No ROS: the bag is written with rosbags."""
from __future__ import annotations

import struct
import subprocess
import sys
import types

import numpy as np
import pytest

from blade_osc import plot
from blade_osc.closed_form import closed_form
from blade_osc.record import BagWriter, qos, read_bag
from blade_osc.scenarios import load_scenario
from blade_osc.simulate import simulate

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, 'not a PNG'
    assert data[12:16] == b'IHDR' and data[-8:-4] == b'IEND', 'PNG without IHDR/IEND'
    return struct.unpack('>II', data[16:24])


def drawn(fig) -> dict:
    """Every line on the figure: axes index -> list of (xdata, ydata)."""
    return {i: [(np.asarray(line.get_xdata()), np.asarray(line.get_ydata()))
                for line in ax.get_lines()] for i, ax in enumerate(fig.axes)}


def assert_each_curve_is_drawn(fig, curves):
    lines = drawn(fig)
    panel_axes = dict(zip(plot.PANELS, range(3)))
    for curve in curves:
        assert any(np.array_equal(x, curve.t) and np.array_equal(y, curve.y)
                   for x, y in lines[panel_axes[curve.panel]]), (curve.panel, curve.label)
    assert sum(map(len, lines.values())) == len(curves)


@pytest.fixture(scope='module')
def transient_iv():
    return plot.build(None, 'transient_iv')


def test_scenario_figure_draws_simulate_for_four_dampings(transient_iv):
    fig, curves = transient_iv
    assert_each_curve_is_drawn(fig, curves)
    scenario = load_scenario('transient_iv')
    runs = [c for c in curves if c.source == 'simulate']
    assert len(runs) == 3 * len(plot.DAMPINGS)
    for damping, (x, r_y, path) in zip(plot.DAMPINGS, zip(*[iter(runs)] * 3)):
        trajectory = simulate(scenario.params.replace(damping=damping), scenario.duration)
        assert (x.panel, r_y.panel, path.panel) == plot.PANELS
        assert np.array_equal(x.t, trajectory.t) and np.array_equal(x.y, trajectory.x)
        assert np.array_equal(r_y.y, trajectory.R_y)
        # The path: rho = |x| at the rod's angle (the far half when x < 0).
        assert np.array_equal(path.y, np.abs(trajectory.x))
        assert np.allclose(np.cos(path.t) * path.y, np.cos(trajectory.theta) * trajectory.x)
        assert f'leaves the rod at {trajectory.t_exit:.3f} s' in x.label  # IV leaves it


def test_closed_form_markers_agree_with_simulate(transient_iv):
    _, curves = transient_iv
    runs = {(c.panel, c.label): c for c in curves if c.source == 'simulate'}
    markers = [c for c in curves if c.source == 'closed_form']
    assert len(markers) == 3 * len(plot.DAMPINGS)
    for marker in markers:
        assert marker.t.size <= 200  # mpmath is slow
        if marker.panel == 'path':
            continue
        run = runs[(marker.panel, marker.label)]
        assert marker.t[-1] == run.t[-1]  # ends where the bead leaves the rod
        scale = np.max(np.abs(run.y))
        assert np.max(np.abs(marker.y - np.interp(marker.t, run.t, run.y))) < 1e-4 * scale


def test_limits_are_drawn(transient_iv):
    _, curves = transient_iv
    limits = {(c.panel, float(c.y[0])) for c in curves if c.source == 'limit'}
    assert limits == {('x', 1.0), ('x', -1.0), ('R_y', 10.0), ('R_y', -10.0), ('path', 1.0)}


def test_axes_are_labelled_with_units(transient_iv):
    fig, _ = transient_iv
    x_axes, r_axes, _ = fig.axes
    assert (x_axes.get_xlabel(), x_axes.get_ylabel()) == ('t [s]', 'x [m]')
    assert (r_axes.get_xlabel(), r_axes.get_ylabel()) == ('t [s]', '$R_y$ [N]')


def test_png_is_written_and_valid(transient_iv, tmp_path):
    import matplotlib.image
    fig, _ = transient_iv
    path = tmp_path / 'iv.png'
    plot.write_png(fig, path)
    assert png_size(path) == (1300, 750)
    assert path.stat().st_size > 30_000
    pixels = matplotlib.image.imread(path)
    assert pixels.shape[:2] == (750, 1300) and pixels.std() > 0.05  # something is drawn


def test_forced_case_is_its_own_damping():
    _, curves = plot.build(None, 'forced')
    runs = [c for c in curves if c.source == 'simulate']
    assert [c.panel for c in runs] == list(plot.PANELS)
    assert 'damping 1 N*s/m' in runs[0].label


# --------------------------------------------------------------------------
# Bags

def write_bag(path, trajectory, every: int = 10,
              topics=('/joint_states', '/reaction_wrench')):
    """A bag like `record` writes, from a simulate() trajectory, at 100 Hz."""
    bag = BagWriter(path)
    types = bag.types.types
    Time, Header = types['builtin_interfaces/msg/Time'], types['std_msgs/msg/Header']
    Vector3 = types['geometry_msgs/msg/Vector3']
    kinds = {'/joint_states': 'sensor_msgs/msg/JointState',
             '/reaction_wrench': 'geometry_msgs/msg/WrenchStamped'}
    for topic in topics:
        bag.add_topic(topic, kinds[topic], [qos(True, False)])
    for k in range(0, trajectory.t.size, every):
        ns = round(trajectory.t[k] * 1e9)
        header = Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id='')
        joint = types['sensor_msgs/msg/JointState'](
            header=header, name=['rotor_joint', 'bead_joint', 'lift_joint'],
            position=np.array([trajectory.theta[k], trajectory.x[k], trajectory.z[k]]),
            velocity=np.array([trajectory.omega[k], trajectory.xdot[k], trajectory.zdot[k]]),
            effort=np.zeros(3))
        wrench = types['geometry_msgs/msg/WrenchStamped'](
            header=Header(stamp=header.stamp, frame_id='bead'),
            wrench=types['geometry_msgs/msg/Wrench'](
                force=Vector3(x=0.0, y=trajectory.R_y[k], z=trajectory.R_z[k]),
                torque=Vector3(x=0.0, y=0.0, z=0.0)))
        for topic, msg in (('/joint_states', joint), ('/reaction_wrench', wrench)):
            if topic in topics:
                bag.write(topic, ns, bytes(bag.types.serialize_cdr(msg, msg.__msgtype__)))
    bag.close()


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    scenario = load_scenario('transient_i')
    trajectory = simulate(scenario.params, 3.0)
    path = tmp_path_factory.mktemp('bags') / 'run'
    write_bag(path, trajectory)
    return path, trajectory


def test_bag_figure_draws_the_messages(bag):
    path, trajectory = bag
    fig, curves = plot.build(str(path), None)
    assert_each_curve_is_drawn(fig, curves)
    by_panel = {c.panel: c for c in curves if c.source == 'bag'}
    sampled = slice(0, None, 10)
    assert np.allclose(by_panel['x'].t, trajectory.t[sampled], rtol=0, atol=1e-9)  # header stamps
    assert np.array_equal(by_panel['x'].y, trajectory.x[sampled])
    assert np.array_equal(by_panel['R_y'].y, trajectory.R_y[sampled])
    assert np.array_equal(by_panel['path'].y, np.abs(trajectory.x[sampled]))
    # Seen from above the bead is on the far side of the shaft while x < 0 (transient I
    # swings through both halves of the rod in 3 s).
    x, theta = trajectory.x[sampled], trajectory.theta[sampled]
    assert (x < 0).any() and (x > 0).any()
    far_side = np.angle(np.exp(1j * (by_panel['path'].t - theta)))
    assert np.allclose(np.abs(far_side[x < 0]), np.pi) and np.allclose(far_side[x > 0], 0.0)


def test_a_bag_of_reaction_wrench_only_gets_the_scenario_model_over_its_span(tmp_path,
                                                                              capsys):
    """Before, its --scenario failed with 'max() arg is an empty sequence'."""
    trajectory = simulate(load_scenario('transient_i').params, 2.0)
    write_bag(tmp_path / 'wrench', trajectory, topics=('/reaction_wrench',))
    fig, curves = plot.build(str(tmp_path / 'wrench'), 'transient_i')
    assert_each_curve_is_drawn(fig, curves)
    assert {c.panel for c in curves if c.source == 'bag'} == {'R_y'}
    marker = next(c for c in curves if c.source == 'closed_form' and c.panel == 'R_y')
    assert marker.t[-1] == pytest.approx(2.0)
    assert np.max(np.abs(marker.y - np.interp(marker.t, trajectory.t, trajectory.R_y))) < 1e-4
    plot.main([str(tmp_path / 'wrench'), '--scenario', 'transient_i',
               '-o', str(tmp_path / 'w.png')])
    out, err = capsys.readouterr()
    assert 'wrote' in out and err == ''  # no x to compare: no warning


def test_bag_with_the_scenario_closed_form(bag):
    path, trajectory = bag
    _, curves = plot.build(str(path), 'transient_i')
    marker = next(c for c in curves if c.source == 'closed_form' and c.panel == 'x')
    assert marker.t[-1] == pytest.approx(3.0)  # as long as the bag's run
    assert np.max(np.abs(marker.y - np.interp(marker.t, trajectory.t, trajectory.x))) < 1e-5


def test_a_bag_drawn_with_another_scenario_is_warned_about(bag, tmp_path, capsys):
    """The closed form of the wrong scenario over a bag drew without a word."""
    path, _ = bag
    _, curves = plot.build(str(path), 'transient_i')
    gap, _ = plot.bag_mismatch(curves, 1.0)
    assert gap < 1e-5  # its own scenario: the sim's RK4 against the closed form
    plot.main([str(path), '--scenario', 'transient_i', '-o', str(tmp_path / 'own.png')])
    assert 'warning' not in capsys.readouterr().err
    _, curves = plot.build(str(path), 'transient_iii')
    gap, when = plot.bag_mismatch(curves, 1.0)
    assert gap > 10 * plot.BAG_MISMATCH and 0.0 < when <= 3.0
    plot.main([str(path), '--scenario', 'transient_iii', '-o', str(tmp_path / 'other.png')])
    err = capsys.readouterr().err
    assert f"the bag's x is {gap:.3g} m from the closed form of transient_iii" in err
    assert (tmp_path / 'other.png').is_file()  # a warning: the figure is still drawn


def test_bag_mismatch_stops_at_the_bags_end_stop():
    """After |x| reaches L the rig is on its end stop, the closed form on an infinite rod."""
    t = np.linspace(0.0, 2.0, 201)
    held = np.minimum(t, 1.0)  # at the stop L = 1 from t = 1 s on
    curves = [plot.Curve('x', 'bag', 'run', t, held),
              plot.Curve('x', 'closed_form', 'model', t[::10], t[::10])]
    assert plot.bag_mismatch(curves, 1.0) == (0.0, 0.0)
    gap, when = plot.bag_mismatch(curves, 1.5)  # with L = 1.5 the hold is a real difference
    assert gap == pytest.approx(1.0) and when == pytest.approx(2.0)
    assert plot.bag_mismatch(curves[:1], 1.0) is None
    back = [plot.Curve('x', 'bag', 'run', np.concatenate((t, t)), np.concatenate((held, held))),
            curves[1]]
    assert plot.bag_mismatch(back, 1.5) is None  # a bag across a ~/reset: not compared
    # A bag that starts on the stop has no free stretch to compare (not the whole bag).
    on_stop = [plot.Curve('x', 'bag', 'run', t, np.ones(t.size)), curves[1]]
    assert plot.bag_mismatch(on_stop, 1.0) is None


def test_a_namespaced_bag_and_a_given_half_length_are_drawn(tmp_path):
    """bag_curves reads joint_states and reaction_wrench in any namespace (a rig run
    under -r __ns:=/rig1), and --half-length replaces the scenario's L in the limits."""
    trajectory = simulate(load_scenario('transient_i').params, 1.0)
    write_bag(tmp_path / 'ns', trajectory)
    renamed = tmp_path / 'rig1'
    bag = BagWriter(renamed)
    for topic, msgtype, _, msg in read_bag(tmp_path / 'ns'):
        if ('/rig1' + topic) not in bag.connections:
            bag.add_topic('/rig1' + topic, msgtype, [qos(True, False)])
        bag.write('/rig1' + topic, 0, bytes(bag.types.serialize_cdr(msg, msgtype)))
    bag.close()
    fig, curves = plot.build(str(renamed), 'transient_i', half_length=2.5)
    by_panel = {c.panel: c for c in curves if c.source == 'bag'}
    assert set(by_panel) == {'x', 'R_y', 'path'}
    assert np.array_equal(by_panel['x'].y, trajectory.x[::10])
    limits = [c for c in curves if c.source == 'limit']
    assert sorted({float(c.y[0]) for c in limits if c.panel == 'x'}) == [-2.5, 2.5]
    assert {float(c.y[0]) for c in limits if c.panel == 'path'} == {2.5}


@pytest.mark.parametrize('every', [10, 50])  # 100 Hz, 20 Hz
def test_a_run_onto_the_end_stop_matches_its_own_scenario(every, tmp_path):
    """Transient IV's own run, held at L from 1.125 s: the last sample before the stop
    bounds the comparison (the line from it to the first held sample cuts the corner,
    1.6e-2 m at 20 Hz, which warned). Against the closed form at 1 kHz, so that some of
    its points fall in that last interval (plot's own markers, 10 a second, may not)."""
    params = load_scenario('transient_iv').params
    trajectory = simulate(params, 2.0, 1e-3)   # it ends at the exit: then held at L to 2 s
    free = trajectory.t < trajectory.t_exit
    held_t = np.arange(np.count_nonzero(free), 2001) * 1e-3
    rig = types.SimpleNamespace(t=np.concatenate((trajectory.t[free], held_t)))
    for name in ('theta', 'x', 'z', 'omega', 'xdot', 'zdot', 'R_y', 'R_z'):
        values = getattr(trajectory, name)[free]
        hold = {'x': 1.0, 'xdot': 0.0}.get(name, values[-1])
        setattr(rig, name, np.concatenate((values, np.full(held_t.size, hold))))
    write_bag(tmp_path / 'iv', rig, every=every)
    recorded = next(c for c in plot.bag_curves(tmp_path / 'iv') if c.panel == 'x')
    t = np.arange(0, 2001) * 1e-3
    x, _ = closed_form(params, t, method='auto')
    gap, when = plot.bag_mismatch([recorded, plot.Curve('x', 'closed_form', 'iv', t, x)], 1.0)
    assert gap < (5e-5 if every == 10 else 1e-3) and when < trajectory.t_exit
    _, curves = plot.build(str(tmp_path / 'iv'), 'transient_iv')   # and as plot draws it
    assert plot.bag_mismatch(curves, 1.0)[0] < plot.BAG_MISMATCH


def test_command_line(bag, tmp_path, capsys):
    path, _ = bag
    out = tmp_path / 'bag.png'
    result = subprocess.run([sys.executable, '-m', 'blade_osc.plot', str(path), '-o', str(out)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert png_size(out) == (1300, 750)
    plot.main(['--scenario', 'transient_v', '-o', str(tmp_path / 'v.png')])
    assert png_size(tmp_path / 'v.png') == (1300, 750)
    with pytest.raises(SystemExit) as exit_info:
        plot.main(['-o', str(tmp_path / 'x.png')])
    assert exit_info.value.code == 2 and 'give a bag directory' in capsys.readouterr().err


@pytest.mark.parametrize('args, words', [
    (['--half-length', 'nan'], 'argument --half-length: nan: must be a finite number > 0'),
    (['--ry-limit', 'nan'], 'argument --ry-limit: nan: must be a finite number > 0'),
    (['--ry-limit', '-3'], 'argument --ry-limit: -3: must be a finite number > 0'),
    (['--half-length', '0'], 'argument --half-length: 0: must be a finite number > 0'),
    (['--ry-limit', '0'], 'argument --ry-limit: 0: must be a finite number > 0'),
])
def test_bad_numbers_are_refused_before_drawing(args, words, tmp_path, capsys):
    """A NaN L ended in a matplotlib traceback, and a NaN limit was drawn as
    "nan N": both exit 2 with the reason, and nothing is written."""
    out = tmp_path / 'x.png'
    with pytest.raises(SystemExit) as exit_info:
        plot.main(['--scenario', 'transient_i', *args, '-o', str(out)])
    assert exit_info.value.code == 2 and words in capsys.readouterr().err
    assert not out.exists()


def test_an_output_in_a_missing_directory_is_refused_first(tmp_path, capsys):
    """It failed with FileNotFoundError after all the work; now at once."""
    out = tmp_path / 'missing' / 'x.png'
    with pytest.raises(SystemExit) as exit_info:
        plot.main(['--scenario', 'transient_i', '-o', str(out)])
    assert exit_info.value.code == 2 and 'no directory' in capsys.readouterr().err
