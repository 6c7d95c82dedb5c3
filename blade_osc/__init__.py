"""blade_osc: a rotating-blade test rig (bead on a spinning rod) for ROS 2.

The physics core (this package minus the *_node modules, node_runtime and
rig) imports nothing from rclpy; the nodes are thin adapters over it.
"""
from .closed_form import closed_form
from .integrator import RigIntegrator
from .omega_law import OmegaRamp, brake_law, setpoint_law, time_of_angle, torque_law
from .params import FIELDS, RigParams
from .scenarios import Scenario, load_scenario, scenario_names
from .simulate import Trajectory, simulate

__all__ = ['FIELDS', 'OmegaRamp', 'RigIntegrator', 'RigParams', 'Scenario', 'Trajectory',
           'brake_law', 'closed_form', 'load_scenario', 'scenario_names', 'setpoint_law',
           'simulate', 'time_of_angle', 'torque_law']
