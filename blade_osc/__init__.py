"""blade_osc: a rotating-blade test rig (bead on a spinning rod) for ROS 2.

The physics core (this package minus the *_node modules) imports nothing from
rclpy; the nodes are thin adapters over it.
"""
from .params import FIELDS, RigParams
from .scenarios import Scenario, load_scenario, scenario_names

__all__ = ['FIELDS', 'RigParams', 'Scenario', 'load_scenario', 'scenario_names']
