"""The physics core runs without ROS.

Core modules are every blade_osc module except the ROS adapters (*_node.py,
node_*.py such as node_runtime.py, rig.py, and the message builders markers.py
and cdr_template.py). They are imported in a subprocess whose sys.meta_path refuses
rclpy, rosidl*, *_msgs and the other ROS Python packages, and their sources
are checked for ROS imports, including ones inside functions.
"""
from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE_DIR = REPO / 'blade_osc'
REQUIRED_CORE = {'blade_osc', 'blade_osc.params', 'blade_osc.scenarios'}

# The same rule in this process (static check) and in the subprocess.
BLOCK_RULE = textwrap.dedent('''
    def is_ros(name):
        top = name.partition('.')[0]
        return (top in ('rclpy', 'rpyutils', 'rcutils')
                or top.startswith(('rosidl', 'rcl_', 'rmw'))
                or top.endswith(('_msgs', '_srvs', '_interfaces')))
''')
namespace: dict = {}
exec(BLOCK_RULE, namespace)
is_ros = namespace['is_ros']


def is_adapter(path: Path) -> bool:
    """A ROS adapter module, allowed to import rclpy."""
    return (path.name.endswith('_node.py') or path.name.startswith('node_')
            or path.name in ('rig.py', 'markers.py', 'cdr_template.py'))


def core_files() -> list[Path]:
    return sorted(p for p in PACKAGE_DIR.rglob('*.py')
                  if not is_adapter(p) and '__pycache__' not in p.parts)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


CHILD = BLOCK_RULE + textwrap.dedent('''
    import importlib, importlib.abc, json, sys, traceback

    class RefuseRos(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if is_ros(name):
                raise ModuleNotFoundError(f'{name} is blocked: the core must not need ROS',
                                          name=name)
            return None

    sys.meta_path.insert(0, RefuseRos())
    report = {'errors': {}}
    for module in json.loads(sys.argv[1]):
        try:
            importlib.import_module(module)
        except BaseException:
            report['errors'][module] = traceback.format_exc()
    try:
        import rclpy  # the blocker must work, or this test proves nothing
        report['rclpy_blocked'] = False
    except ModuleNotFoundError:
        report['rclpy_blocked'] = True
    try:
        import blade_osc
        from blade_osc import RigParams
        params = RigParams()
        moved = params.replace(x0=0.25, omega0=5)
        assert moved.x0 == 0.25 and moved.omega0 == 5.0 and params.x0 == 0.0
        from blade_osc.scenarios import load_scenario, scenario_names
        report['scenarios'] = {name: load_scenario(name).duration for name in scenario_names()}
        report['package'] = blade_osc.__file__
    except BaseException:
        report['errors']['RigParams'] = traceback.format_exc()
    report['ros_loaded'] = sorted(m for m in sys.modules if is_ros(m))
    print(json.dumps(report))
''')


def test_core_modules_listed():
    names = {module_name(p) for p in core_files()}
    assert REQUIRED_CORE <= names, sorted(names)


def test_core_imports_and_runs_with_ros_blocked(tmp_path):
    modules = sorted({module_name(p) for p in core_files()} | REQUIRED_CORE)
    env = dict(os.environ)
    # The source tree first, whatever is installed; cwd outside it.
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(REPO), env.get('PYTHONPATH')]))
    result = subprocess.run([sys.executable, '-c', CHILD, json.dumps(modules)],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr[-4000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report['rclpy_blocked'], 'the import blocker let rclpy through'
    assert not report['errors'], '\n'.join(
        f'--- {module}:\n{error}' for module, error in report['errors'].items())
    assert Path(report['package']).is_relative_to(REPO), report['package']
    assert report['scenarios'], 'no scenario loaded'
    assert report['ros_loaded'] == []


def ros_imports(source: str, filename: str) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found += [(node.lineno, name) for name in names if is_ros(name)]
    return [f'line {line}: {name}' for line, name in sorted(found)]


@pytest.mark.parametrize('path', core_files(), ids=lambda p: str(p.relative_to(REPO)))
def test_core_source_has_no_ros_import(path):
    assert ros_imports(path.read_text(encoding='utf-8'), str(path)) == []


def test_static_check_catches_rclpy():
    source = 'import numpy\ndef f():\n    from rclpy.node import Node\nimport std_msgs.msg\n'
    assert ros_imports(source, '<test>') == ['line 3: rclpy.node', 'line 4: std_msgs.msg']
    assert ros_imports('"""uses rclpy"""\nimport rclpyx\n', '<test>') == []
