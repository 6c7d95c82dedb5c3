"""The paper's scenarios (transients I-V and the forced case), stored as ROS
parameter files in config/scenarios/ so that the same file configures both
`simulate()` and the simulator node (`--params-file`).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import yaml

from .params import ALL_FIELDS, RigParams

# Keys a scenario file may carry besides RigParams fields.
SCENARIO_KEYS = {'duration'}


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    params: RigParams
    duration: float  # the paper's span, s


def config_dir() -> Path:
    """config/ of this package: the source tree, a pip prefix, or an ament share dir."""
    candidates = [Path(__file__).resolve().parents[1] / 'config',
                  Path(sys.prefix) / 'share' / 'blade_osc' / 'config']
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('blade_osc')) / 'config')
    except Exception:  # ament_index absent, or the package not in the index
        pass
    for candidate in candidates:
        if (candidate / 'scenarios').is_dir():
            return candidate
    raise FileNotFoundError(f'blade_osc config directory not found in {candidates}')


def scenario_names() -> list[str]:
    return sorted(p.stem for p in (config_dir() / 'scenarios').glob('*.yaml'))


def read_ros_parameters(path: Path, node_name: str = 'blade_sim') -> dict:
    """The parameters a ROS parameter file gives node `node_name`: its
    `/**: ros__parameters:` section, overridden by its own `node_name:` one."""
    with open(path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
    if not isinstance(document, dict) or '/**' not in document:
        raise ValueError(f'{path}: expected a "/**: ros__parameters:" mapping')
    values = {}
    for section in ('/**', node_name):
        entries = (document.get(section) or {}).get('ros__parameters', {})
        if not isinstance(entries, dict):
            raise ValueError(f'{path}: {section}: ros__parameters must be a mapping')
        values.update(entries)
    return values


def load_scenario(name: str, **overrides) -> Scenario:
    """Scenario `name` (see scenario_names()), with RigParams fields overridden."""
    path = config_dir() / 'scenarios' / f'{name}.yaml'
    if not path.is_file():
        raise ValueError(f'unknown scenario {name!r}; known: {", ".join(scenario_names())}')
    values = read_ros_parameters(path)
    unknown = set(values) - set(ALL_FIELDS) - SCENARIO_KEYS
    if unknown:
        raise ValueError(f'{path}: unknown keys {sorted(unknown)}')
    duration = float(values.pop('duration', 10.0))
    values.update(overrides)
    with open(path, encoding='utf-8') as stream:
        first = stream.readline().lstrip('# ').strip()
    return Scenario(name, first, RigParams(**values), duration)
