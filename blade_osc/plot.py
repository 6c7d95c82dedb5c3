"""`plot`: the paper's figures as a PNG, from a scenario (no ROS) or a bag.

    plot --scenario transient_iv -o iv.png      # simulate() and the closed form
    plot run1 -o run1.png                       # a bag written by `record`
    plot run1 --scenario transient_i -o r.png   # the bag with the scenario's closed form

Three panels: x(t) with the end stops +-L; R_y(t) with +-ry_limit; and the
bead's path seen from above, the polar curve rho(theta) with the rod's reach
rho = L. For a scenario every panel shows the damping values 0, 0.5, 1 and
2 N*s/m (the paper's A, 1/s, since m = 1 kg) of transients I-V, or the
forced case's own damping; simulate() draws the lines and the closed form
(blade_osc.closed_form, mpmath, so few points) the markers. A run that
leaves the rod ends at |x| = L. `figure()` returns the figure and every
curve it drew, so tests can compare the drawing with its sources.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use('Agg')  # files only: no display, and the same output everywhere

from matplotlib.figure import Figure  # noqa: E402

from .closed_form import closed_form  # noqa: E402
from .dynamics import Coefficients, reactions  # noqa: E402
from .omega_law import brake_law  # noqa: E402
from .params import RigParams  # noqa: E402
from .scenarios import config_dir, load_scenario, read_ros_parameters, scenario_names  # noqa: E402
from .simulate import simulate  # noqa: E402

DAMPINGS = (0.0, 0.5, 1.0, 2.0)  # N*s/m: four A values (the paper's are not given; README)
# Closed-form markers per second of curve, and at most per curve: mpmath
# takes ~3 ms a point (30 ms when forced).
CLOSED_FORM_RATE = 10.0  # 1/s
CLOSED_FORM_POINTS = 200
PANELS = ('x', 'R_y', 'path')


@dataclass
class Curve:
    panel: str  # 'x', 'R_y' or 'path'
    source: str  # 'simulate', 'closed_form', 'bag' or 'limit'
    label: str
    t: np.ndarray  # s; for 'path' the polar angle, rad
    y: np.ndarray  # m or N; for 'path' the distance rho from the shaft, m


def polar_path(theta: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bead seen from above: at x < 0 it is on the far half of the rod."""
    return theta + np.where(x < 0.0, math.pi, 0.0), np.abs(x)


def rig_defaults() -> dict:
    return read_ros_parameters(config_dir() / 'rig.yaml')


def model_curves(params: RigParams, t_end: float, label: str,
                 with_simulate: bool = True) -> list[Curve]:
    """simulate() (lines) and the closed form (markers) for one parameter set."""
    curves = []
    trajectory = simulate(params, t_end)
    if with_simulate:
        if trajectory.t_exit is not None:
            label += f', leaves the rod at {trajectory.t_exit:.3f} s'
        angle, rho = polar_path(trajectory.theta, trajectory.x)
        curves += [Curve('x', 'simulate', label, trajectory.t, trajectory.x),
                   Curve('R_y', 'simulate', label, trajectory.t, trajectory.R_y),
                   Curve('path', 'simulate', label, angle, rho)]
    # Up to where the bead leaves the rod: beyond, the closed form is an infinite rod.
    points = min(CLOSED_FORM_POINTS, max(25, round(CLOSED_FORM_RATE * trajectory.t[-1]) + 1))
    t = np.linspace(0.0, trajectory.t[-1], points)
    x, xdot = (np.asarray(values, dtype=float) for values in closed_form(params, t))
    law = brake_law(params)
    r_y, _ = reactions(Coefficients.of(params), law.omega_array(t), law.omega_dot_array(t),
                       x, xdot, 0.0)
    theta = np.array([law.angle(value) for value in t])
    angle, rho = polar_path(theta, x)
    curves += [Curve('x', 'closed_form', label, t, x),
               Curve('R_y', 'closed_form', label, t, np.asarray(r_y, dtype=float)),
               Curve('path', 'closed_form', label, angle, rho)]
    return curves


def scenario_curves(name: str) -> list[Curve]:
    scenario = load_scenario(name)
    dampings = (scenario.params.damping,) if name == 'forced' else DAMPINGS
    curves = []
    for damping in dampings:
        params = scenario.params.replace(damping=damping)
        curves += model_curves(params, scenario.duration,
                               f'damping {damping:g} N*s/m (A = {params.damping_rate:g} 1/s)')
    return curves


def sim_time(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def bag_curves(path: Path | str) -> list[Curve]:
    """x(t), R_y(t) and the path from a bag's joint_states and reaction_wrench
    (any namespace), against the messages' header stamps: sim time."""
    from .record import read_bag  # rosbags: only needed for bags
    joints, wrenches = [], []
    for topic, msgtype, _, msg in read_bag(path):
        if msgtype == 'sensor_msgs/msg/JointState' and topic.endswith('joint_states'):
            names = list(msg.name)
            rotor, bead = names.index('rotor_joint'), names.index('bead_joint')
            joints.append((sim_time(msg), msg.position[rotor], msg.position[bead]))
        elif msgtype == 'geometry_msgs/msg/WrenchStamped' and topic.endswith('reaction_wrench'):
            wrenches.append((sim_time(msg), msg.wrench.force.y))
    if not joints and not wrenches:
        raise ValueError(f'{path}: no joint_states or reaction_wrench messages')
    label = f'recorded ({Path(path).name})'
    curves = []
    if joints:
        t, theta, x = (np.array(column) for column in zip(*joints))
        angle, rho = polar_path(theta, x)
        curves += [Curve('x', 'bag', label, t, x), Curve('path', 'bag', label, angle, rho)]
    if wrenches:
        t, r_y = (np.array(column) for column in zip(*wrenches))
        curves.append(Curve('R_y', 'bag', label, t, r_y))
    return curves


# How far a bag's x may stray from the closed form of the scenario it is drawn with before
# plot says so: the sim's RK4 at 1 kHz is within 1e-6 m of it, the bag's straight lines
# between 100 Hz samples within ~2e-5 m, and a command that takes effect a wake-up late
# moves x by ~1e-4 m; another scenario's run is off by 0.1 m or more.
BAG_MISMATCH = 0.01  # m


def bag_mismatch(curves: list[Curve], half_length: float) -> tuple[float, float] | None:
    """(max |x_bag - x_closed_form|, its time) over the closed form's markers up to the bag's
    last sample before its first |x| >= L (an end stop, which the closed form's infinite rod
    does not have; between the two samples the bag's line cuts the corner); None without
    both curves, a common span, or with sim time going back in the bag (a ~/reset)."""
    recorded = next((c for c in curves if c.panel == 'x' and c.source == 'bag'), None)
    model = next((c for c in curves if c.panel == 'x' and c.source == 'closed_form'), None)
    if (recorded is None or model is None or recorded.t.size < 2
            or np.any(np.diff(recorded.t) < 0.0)):
        return None
    at_stop = np.flatnonzero(np.abs(recorded.y) >= half_length)
    if at_stop.size and at_stop[0] == 0:
        return None
    t_end = recorded.t[at_stop[0] - 1] if at_stop.size else recorded.t[-1]
    inside = (model.t >= recorded.t[0]) & (model.t <= t_end)
    if not inside.any():
        return None
    gap = np.abs(np.interp(model.t[inside], recorded.t, recorded.y) - model.y[inside])
    worst = int(np.argmax(gap))
    return float(gap[worst]), float(model.t[inside][worst])


def limit_curves(curves: list[Curve], half_length: float, ry_limit: float) -> list[Curve]:
    times = [c.t for c in curves if c.panel != 'path' and c.t.size]
    span = np.array([min(t[0] for t in times), max(t[-1] for t in times)])
    circle = np.linspace(0.0, 2.0 * math.pi, 361)
    return [Curve('x', 'limit', f'end stops +-L = +-{half_length:g} m', span,
                  np.full(2, half_length)),
            Curve('x', 'limit', '', span, np.full(2, -half_length)),
            Curve('R_y', 'limit', f'+-ry_limit = +-{ry_limit:g} N', span, np.full(2, ry_limit)),
            Curve('R_y', 'limit', '', span, np.full(2, -ry_limit)),
            Curve('path', 'limit', f'rod reach L = {half_length:g} m', circle,
                  np.full(circle.size, half_length))]


def figure(curves: list[Curve], title: str, half_length: float, ry_limit: float):
    """The figure, and every curve drawn on it (the limits included), in drawing order."""
    curves = curves + limit_curves(curves, half_length, ry_limit)
    fig = Figure(figsize=(13.0, 7.5), dpi=100, layout='constrained')
    grid = fig.add_gridspec(2, 2, width_ratios=(1.7, 1.0))
    axes = {'x': fig.add_subplot(grid[0, 0]), 'R_y': fig.add_subplot(grid[1, 0]),
            'path': fig.add_subplot(grid[:, 1], projection='polar')}
    colours = {}  # label -> colour: a run's line and its closed form match
    cycle = iter(matplotlib.rcParams['axes.prop_cycle'].by_key()['color'] * 4)
    in_legend = set()  # (panel, entry): runs are named in the x panel only
    for curve in curves:
        ax = axes[curve.panel]
        if curve.source == 'limit':
            ax.plot(curve.t, curve.y, color='red', linestyle='--', linewidth=1.0,
                    label=curve.label or None)
            continue
        if curve.label not in colours:
            colours[curve.label] = next(cycle)
        entry = 'closed form (markers)' if curve.source == 'closed_form' else curve.label
        label = entry if curve.panel == 'x' and (curve.panel, entry) not in in_legend else None
        in_legend.add((curve.panel, entry))
        if curve.source == 'closed_form':
            ax.plot(curve.t, curve.y, linestyle='none', marker='o', markersize=3.5,
                    markerfacecolor='none', color=colours[curve.label], label=label)
        else:
            ax.plot(curve.t, curve.y, linewidth=1.4, color=colours[curve.label], label=label)
    axes['x'].set(xlabel='t [s]', ylabel='x [m]', title='bead position along the rod, x(t)')
    axes['R_y'].set(xlabel='t [s]', ylabel=r'$R_y$ [N]',
                    title=r'side reaction of the rod, $R_y = m(2\omega\dot{x} + \dot{\omega}x)$')
    axes['path'].set_title(r'path seen from above: $\rho$ [m] against $\theta$', pad=20)
    axes['path'].set_rmax(1.08 * half_length)
    for name in ('x', 'R_y'):
        axes[name].grid(True, alpha=0.3)
        axes[name].legend(fontsize=7, loc='best')
    axes['path'].legend(fontsize=7, loc='upper left', bbox_to_anchor=(0.0, -0.05))
    fig.suptitle(title, fontsize=10)
    return fig, curves


def write_png(fig, path: Path | str) -> None:
    fig.savefig(path, format='png')


def build(bag: str | None, scenario: str | None, ry_limit: float | None = None,
          half_length: float | None = None):
    """The figure and its curves for a bag, a scenario, or a bag with a scenario's model."""
    defaults = rig_defaults()
    ry_limit = float(defaults['ry_limit']) if ry_limit is None else ry_limit
    if scenario:
        loaded = load_scenario(scenario)
        length = loaded.params.half_length
        title = f'{scenario}: {loaded.description.rstrip(",")}'
    else:
        length = float(defaults['half_length'])
    length = length if half_length is None else half_length
    if bag is None:
        return figure(scenario_curves(scenario), title, length, ry_limit)
    curves = bag_curves(bag)
    if scenario:
        # The bag's own run is the line; the model of the scenario it ran adds markers, over
        # the bag's span (its joint_states', or its reaction_wrench's when it has only those).
        curves += model_curves(loaded.params, max(c.t[-1] for c in curves if c.panel != 'path'),
                               scenario, with_simulate=False)
        title = f'bag {bag}, with the closed form of {scenario}'
    else:
        title = f'bag {bag}'
    return figure(curves, title, length, ry_limit)


def positive(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = float(text)
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f'{text}: must be a finite number > 0')
    return value


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog='plot', description='Draw x(t), R_y(t) and the path rho(theta) of a bag or of '
        'a paper scenario into a PNG.')
    parser.add_argument('bag', nargs='?', help='bag directory (written by record)')
    parser.add_argument('--scenario', choices=scenario_names(),
                        help='a paper scenario: simulate() and the closed form (with a bag: '
                        'the closed form over the bag)')
    parser.add_argument('-o', '--output', required=True, type=Path, help='PNG file to write')
    parser.add_argument('--ry-limit', type=positive, help='R_y limit drawn, N (default: '
                        'ry_limit of config/rig.yaml)')
    parser.add_argument('--half-length', type=positive, help='L drawn, m (default: the '
                        'scenario\'s, else config/rig.yaml)')
    options = parser.parse_args(argv)
    if options.bag is None and options.scenario is None:
        parser.error('give a bag directory, --scenario NAME, or both')
    if not options.output.parent.is_dir():  # before the work, not after it
        parser.error(f'-o {options.output}: no directory {options.output.parent}')
    try:
        fig, curves = build(options.bag, options.scenario, options.ry_limit,
                            options.half_length)
    except (ValueError, FileNotFoundError) as error:
        parser.error(str(error))
    if options.bag is not None and options.scenario is not None:
        length = options.half_length or load_scenario(options.scenario).params.half_length
        mismatch = bag_mismatch(curves, length)
        if mismatch is not None and mismatch[0] > BAG_MISMATCH:
            print(f'plot: warning: the bag\'s x is {mismatch[0]:.3g} m from the closed form of '
                  f'{options.scenario} at t = {mismatch[1]:.3f} s (more than {BAG_MISMATCH:g} '
                  'm): a run of another scenario or rig, or one that a command or the '
                  'interlock changed', file=sys.stderr)
    write_png(fig, options.output)
    print(f'plot: wrote {options.output} ({sum(c.source != "limit" for c in curves)} curves)')


if __name__ == '__main__':
    main()
