"""config/rig.yaml sets the nodes' defaults; simulate(), load_scenario(), the
dataclasses and the parameter tables of the code have their own, for use
without ROS. They must be the same values, and the file must name every
parameter the nodes declare, so that it stays the one place to read them."""
import dataclasses

from blade_osc.emulator import Limits
from blade_osc.params import ALL_FIELDS, RigParams
from blade_osc.safety import OWN_PARAMETERS
from blade_osc.sim_node import SIM_PARAMETERS, package_defaults


def test_rig_yaml_names_every_parameter_with_the_codes_default():
    defaults = package_defaults()
    rig = RigParams()
    # Each table on its own: both nodes declare max_brake_torque, max_omega and max_angular_accel.
    tables = {'RigParams': {name: getattr(rig, name) for name in ALL_FIELDS},
              'SIM_PARAMETERS': {name: spec[0] for name, spec in SIM_PARAMETERS.items()},
              'OWN_PARAMETERS': {name: spec[0] for name, spec in OWN_PARAMETERS.items()}}
    for table, code in tables.items():
        missing = sorted(set(code) - set(defaults))
        assert not missing, f'{table}: not in config/rig.yaml: {missing}'
        differ = {name: (defaults[name], value) for name, value in code.items()
                  if defaults[name] != value or type(defaults[name]) is not type(value)}
        assert not differ, f'{table}: config/rig.yaml against the code (yaml, code): {differ}'
    limits = Limits()
    assert {field.name: defaults[field.name] for field in dataclasses.fields(Limits)} \
        == dataclasses.asdict(limits)
