"""The package as ROS 2 tools see it.

A real `colcon build` (colcon-common-extensions and ros-jazzy-ament-package
from requirements-test.txt) of a copy of this repository into a temporary
directory, then the files `ros2 run` and `ros2 launch` rely on. The source
tree is copied first so that nothing is written into the repository. Also:
package.xml, the loopback DDS profile, and the conftest helpers that keep
DDS traffic on loopback.
"""
from __future__ import annotations

import ast
import configparser
import importlib.util
import json
import math
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import conftest

REPO = conftest.REPO
PACKAGE = 'blade_osc'
# Not copied: VCS data, virtual environments (their share/ holds other
# packages' package.xml, which colcon would find), build outputs, caches.
TOP_LEVEL_IGNORE = {'.git', '.venv', 'venv', 'build', 'install', 'log', 'runs',
                    '.pytest_cache', '.hypothesis'}
ANYWHERE_IGNORE = shutil.ignore_patterns('*.egg-info', '__pycache__', '*.pyc')


def _copy_ignore(directory, names):
    ignored = set(ANYWHERE_IGNORE(directory, names))
    if Path(directory) == REPO:
        ignored |= TOP_LEVEL_IGNORE & set(names)
    return ignored


COLCON_TIMEOUT = 300  # s; the build itself takes a few seconds


def _colcon_missing() -> str | None:
    if importlib.util.find_spec('colcon_core') is None:
        return 'colcon is not installed (pip install -r requirements-test.txt)'
    if importlib.util.find_spec('colcon_ros') is None:
        return 'colcon-ros is not installed (pip install -r requirements-test.txt)'
    return None


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """install/ of `colcon build --merge-install` of a copy of the repository."""
    reason = _colcon_missing()
    if reason:
        pytest.skip(reason)
    top = tmp_path_factory.mktemp('colcon')
    source = top / 'src' / PACKAGE
    shutil.copytree(REPO, source, ignore=_copy_ignore)
    before = sorted(os.listdir(REPO))

    env = dict(os.environ)
    # A hermetic build: no underlay, no user colcon defaults, this interpreter.
    for name in ('AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'CMAKE_PREFIX_PATH',
                 'PYTHONPATH', 'COLCON_DEFAULTS_FILE'):
        env.pop(name, None)
    env['COLCON_HOME'] = str(top / 'colcon_home')
    env['PATH'] = os.pathsep.join([str(Path(sys.executable).parent), env.get('PATH', '')])
    command = [
        sys.executable, '-c', 'import sys; from colcon_core.command import main; sys.exit(main())',
        '--log-base', str(top / 'log'),
        'build',
        '--base-paths', str(top / 'src'),
        '--build-base', str(top / 'build'),
        '--install-base', str(top / 'install'),
        '--merge-install',
        '--event-handlers', 'console_direct+',
    ]
    result = subprocess.run(command, cwd=top, env=env, stdin=subprocess.DEVNULL,
                            capture_output=True, text=True, timeout=COLCON_TIMEOUT)
    assert result.returncode == 0, (
        f'colcon build failed ({result.returncode}):\n{result.stdout[-6000:]}\n'
        f'{result.stderr[-4000:]}')
    assert 'Summary: 1 package finished' in result.stdout, result.stdout[-3000:]
    assert sorted(os.listdir(REPO)) == before, 'colcon build wrote into the repository'
    return top / 'install'


def _site_packages(install: Path) -> Path:
    found = sorted(install.glob('lib/python3*/site-packages'))
    assert len(found) == 1, f'expected one site-packages under {install}/lib, found {found}'
    return found[0]


def _console_scripts() -> dict[str, str]:
    """console_scripts of setup.py, read without running it."""
    import ast
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = ast.literal_eval(value)
                    return dict(map(str.strip, e.split('=', 1)) for e in entries)
    raise AssertionError('setup.py declares no console_scripts')


# --------------------------------------------------------------------------
# The colcon install space.

def test_ament_index_marker(colcon_install):
    marker = colcon_install / 'share/ament_index/resource_index/packages' / PACKAGE
    assert marker.is_file(), marker


def test_package_xml_installed(colcon_install):
    installed = colcon_install / 'share' / PACKAGE / 'package.xml'
    assert installed.is_file()
    assert installed.read_bytes() == (REPO / 'package.xml').read_bytes()


@pytest.mark.parametrize('folder, pattern', [
    ('launch', '*.launch.py'), ('config', '*.yaml'), ('config/scenarios', '*.yaml'),
    ('config/profiles', '*.csv'), ('urdf', '*.urdf')])
def test_share_files_installed(colcon_install, folder, pattern):
    """What ros2 launch, --params-file and the nodes' config lookup read from
    share/blade_osc: every source file, byte for byte."""
    source = sorted((REPO / folder).glob(pattern))
    assert source, f'no {folder}/{pattern} in the repository'
    installed = colcon_install / 'share' / PACKAGE / folder
    assert sorted(p.name for p in installed.glob(pattern)) == [p.name for p in source]
    for path in source:
        assert (installed / path.name).read_bytes() == path.read_bytes(), path


@pytest.mark.parametrize('name', ['sim', 'monitor', 'sweep'])
def test_executables_where_ros2_run_looks(colcon_install, name):
    assert name in _console_scripts(), f'setup.py has no console script {name!r}'
    executable = colcon_install / 'lib' / PACKAGE / name
    assert executable.is_file(), f'{executable} missing: ros2 run {PACKAGE} {name} would fail'
    assert os.access(executable, os.X_OK), f'{executable} is not executable'
    assert executable.read_text().startswith('#!'), f'{executable} has no shebang'


def test_every_console_script_installed(colcon_install):
    scripts = _console_scripts()
    for name in scripts:
        assert os.access(colcon_install / 'lib' / PACKAGE / name, os.X_OK), name
    # The scripts find their entry points through this egg-info.
    egg_infos = list(_site_packages(colcon_install).glob(f'{PACKAGE}-*.egg-info'))
    assert len(egg_infos) == 1, egg_infos
    entry_points = configparser.ConfigParser()
    entry_points.read(egg_infos[0] / 'entry_points.txt')
    assert {k: v.strip() for k, v in entry_points['console_scripts'].items()} == scripts


def test_installed_sweep_runs(colcon_install, tmp_path):
    """lib/blade_osc/sweep (no ROS) on a tiny grid, with a scenario from the install's share."""
    command = [str(colcon_install / 'lib' / PACKAGE / 'sweep'), '--scenario', 'transient_iv',
               '--k2', '0,8', '--q=-0.1', '--damping', '1', '--t-end', '1', '--dt', '1e-2',
               '--workers', '1', '-o', str(tmp_path / 'out')]
    # cwd outside the repository, so the source tree cannot be picked up.
    result = subprocess.run(command, cwd=tmp_path, env=_installed_env(colcon_install),
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert f'wrote {tmp_path / "out" / "sweep.csv"}' in result.stdout, result.stdout
    lines = (tmp_path / 'out' / 'sweep.csv').read_text().splitlines()
    assert lines[0].startswith('k2 [N/m],q [1/s],damping [N*s/m]') and len(lines) == 3, lines
    assert (tmp_path / 'out' / 'sweep.png').read_bytes()[:4] == b'\x89PNG'


def test_loopback_profile_installed(colcon_install):
    installed = _site_packages(colcon_install) / PACKAGE / 'dds' / 'fastdds-loopback.xml'
    assert installed.is_file(), installed
    assert installed.read_bytes() == conftest.LOOPBACK_PROFILE.read_bytes()


def test_imports_from_install_space(colcon_install, tmp_path):
    site = _site_packages(colcon_install)
    env = dict(os.environ, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(colcon_install))
    code = textwrap.dedent('''
        import json, sys
        import blade_osc, blade_osc.dds, blade_osc.scenarios
        print(json.dumps({
            'package': blade_osc.__file__,
            'profile': str(blade_osc.dds.PROFILE),
            'profile_exists': blade_osc.dds.PROFILE.is_file(),
            'config': str(blade_osc.scenarios.config_dir()),
            'scenarios': blade_osc.scenarios.scenario_names(),
            'forced_x0': blade_osc.load_scenario('forced').params.x0,
        }))
    ''')
    # cwd outside the repository, so the source tree cannot be picked up.
    result = subprocess.run([sys.executable, '-c', code], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    found = json.loads(result.stdout.strip().splitlines()[-1])
    assert Path(found['package']).is_relative_to(site), found
    assert Path(found['profile']).is_relative_to(site) and found['profile_exists'], found
    config = Path(found['config'])
    venv_config = Path(sys.prefix) / 'share' / PACKAGE / 'config'
    assert config in (colcon_install / 'share' / PACKAGE / 'config', venv_config), found
    assert found['scenarios'] == sorted(p.stem for p in (REPO / 'config/scenarios').glob('*.yaml'))


def _installed_env(install: Path) -> dict:
    """The environment `ros2 run` gives an executable of the install space:
    its site-packages first (the interpreter of the shebang brings the venv's
    rclpy), its prefix in the ament index, and this session's loopback DDS
    set-up and domain (inherited from os.environ, see conftest)."""
    env = dict(os.environ, PYTHONPATH=str(_site_packages(install)),
               AMENT_PREFIX_PATH=str(install), PYTHONUNBUFFERED='1')
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(conftest.LOOPBACK_PROFILE)
    return env


def _stop(process: subprocess.Popen, timeout: float) -> float:
    """SIGINT (what Ctrl-C on `ros2 run` sends); SIGKILL if it outlives
    `timeout`. The seconds it took to exit."""
    start = time.monotonic()
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=30)
        return math.inf
    return time.monotonic() - start


def test_installed_executables_run_with_ros_args(colcon_install, tmp_path, assert_loopback_only):
    """lib/blade_osc/sim (and monitor) started as `ros2 run blade_osc sim --ros-args
    --params-file ...` would start them: the sim publishes joint_states, the
    monitor its ~/safe, and each exits with 0 within a few seconds of SIGINT."""
    if importlib.util.find_spec('rclpy') is None:
        pytest.skip('rclpy is not installed (pip install -r requirements.txt)')
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    lib = colcon_install / 'lib' / PACKAGE
    share_config = colcon_install / 'share' / PACKAGE / 'config'
    # The monitor module is being written in parallel: run it once it is installed.
    with_monitor = (_site_packages(colcon_install) / PACKAGE / 'monitor_node.py').is_file()
    env = _installed_env(colcon_install)
    params = ['--ros-args', '--params-file', str(share_config / 'rig.yaml')]
    commands = {'sim': [str(lib / 'sim'), *params, '--params-file',
                        str(share_config / 'scenarios' / 'transient_i.yaml')]}
    if with_monitor:
        commands['monitor'] = [str(lib / 'monitor'), *params]
    for command in commands.values():
        assert os.access(command[0], os.X_OK), command[0]

    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('layout_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    seen = {'joint_states': [], 'safe': []}
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(JointState, '/joint_states', seen['joint_states'].append, reliable)
    node.create_subscription(Bool, '/blade_monitor/safe', seen['safe'].append, latched)
    processes, logs = {}, {}
    try:
        for name, command in commands.items():
            logs[name] = open(tmp_path / f'{name}.log', 'w+')
            # cwd outside the repository, so the source tree cannot be picked up.
            processes[name] = subprocess.Popen(command, cwd=tmp_path, env=env,
                                               stdin=subprocess.DEVNULL, stdout=logs[name],
                                               stderr=subprocess.STDOUT, text=True)

        def output(name):
            logs[name].flush()
            return (tmp_path / f'{name}.log').read_text()[-3000:]

        wanted = ['joint_states'] + (['safe'] if with_monitor else [])
        deadline = time.monotonic() + 60
        while not all(seen[topic] for topic in wanted):
            for name, process in processes.items():
                assert process.poll() is None, f'{name} exited ({process.returncode}):\n' \
                                               f'{output(name)}'
            assert time.monotonic() < deadline, \
                f'nothing on {[t for t in wanted if not seen[t]]}:\n' + \
                '\n'.join(output(name) for name in processes)
            executor.spin_once(timeout_sec=0.05)
        message = seen['joint_states'][-1]
        assert list(message.name) == ['rotor_joint', 'bead_joint', 'lift_joint']
        assert all(map(math.isfinite, list(message.position) + list(message.velocity)))
        assert assert_loopback_only([p.pid for p in processes.values()]), 'no UDP socket bound'
        for name, process in processes.items():
            seconds = _stop(process, timeout=10)
            assert seconds < 5, f'{name} took {seconds:.1f} s to exit on SIGINT:\n{output(name)}'
            assert process.returncode == 0, f'{name}: exit code {process.returncode}:\n' \
                                            f'{output(name)}'
            assert 'Traceback' not in output(name), output(name)
    finally:
        for process in processes.values():
            _stop(process, timeout=5)
        for log in logs.values():
            log.close()
        executor.shutdown(timeout_sec=5)
        node.destroy_node()
        context.try_shutdown()


# --------------------------------------------------------------------------
# package.xml

def _package_xml():
    return ET.parse(REPO / 'package.xml').getroot()


def test_package_xml_format_3():
    root = _package_xml()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    for tag in ('version', 'description', 'maintainer', 'license'):
        assert (root.findtext(tag) or '').strip(), f'package.xml lacks <{tag}>'


# The rosdep keys of the Python libraries the package imports (a ROS package's
# key is its own name); rosbags has none (package.xml says to pip install it).
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'mpmath': 'python3-mpmath',
               'yaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib'}
NO_ROSDEP_KEY = {'rosbags'}


def _imported_distributions() -> set:
    """Top-level names of every non-stdlib module the installed code imports
    (the package and its launch file), inside functions too."""
    names = set()
    for path in [*(REPO / PACKAGE).rglob('*.py'), *(REPO / 'launch').glob('*.py')]:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {alias.name.split('.')[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names.add(node.module.split('.')[0])
    return {name for name in names if name not in sys.stdlib_module_names and name != PACKAGE}


def test_package_xml_exec_depends_cover_every_import():
    root = _package_xml()
    depends = {e.text.strip() for e in root.findall('exec_depend')}
    depends |= {e.text.strip() for e in root.findall('depend')}
    imported = _imported_distributions()
    assert {'rclpy', 'sensor_msgs', 'numpy', 'launch_ros', 'rosbags'} <= imported  # the scan works
    required = {ROSDEP_KEYS.get(name, name) for name in imported - NO_ROSDEP_KEY}
    assert required <= depends, f'missing exec_depend: {sorted(required - depends)}'
    assert 'pip install rosbags' in (REPO / 'package.xml').read_text()  # its comment


def test_package_xml_build_type():
    assert _package_xml().findtext('export/build_type') == 'ament_python'


# --------------------------------------------------------------------------
# The loopback DDS profile and the test session's environment.

NS = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_loopback_profile_allows_only_127_0_0_1():
    root = ET.parse(conftest.LOOPBACK_PROFILE).getroot()
    participant = root.find('p:participant[@is_default_profile="true"]', NS)
    assert participant is not None, 'no default participant profile'
    assert participant.findtext('p:rtps/p:useBuiltinTransports', namespaces=NS) == 'false'
    descriptors = {d.findtext('p:transport_id', namespaces=NS): d
                   for d in root.findall('p:transport_descriptors/p:transport_descriptor', NS)}
    used = [t.text for t in participant.findall('p:rtps/p:userTransports/p:transport_id', NS)]
    assert used and set(used) <= set(descriptors)
    for transport_id in used:
        descriptor = descriptors[transport_id]
        kind = descriptor.findtext('p:type', namespaces=NS)
        assert kind in ('UDPv4', 'SHM'), f'{transport_id}: transport {kind} not allowed'
        if kind == 'UDPv4':
            allowed = [a.text for a in descriptor.findall('p:interfaceWhiteList/p:address', NS)]
            assert allowed == ['127.0.0.1'], f'{transport_id}: whitelist {allowed}'
    addresses = [a.text for a in root.iter(f'{{{NS["p"]}}}address')]
    assert addresses and all(a.startswith('127.') for a in addresses), addresses


@pytest.mark.parametrize('user, applied', [
    ({}, True),
    # A .bashrc's ROS_LOCALHOST_ONLY=1 made the sim bind 0.0.0.0 and the machine's address.
    ({'ROS_LOCALHOST_ONLY': '1', 'ROS_STATIC_PEERS': '10.0.0.2', 'ROS_DISCOVERY_SERVER': 'x',
      'ROS_SUPER_CLIENT': 'true', 'FASTDDS_ENVIRONMENT_FILE': '/etc/fastdds.json',
      'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
     True),
    ({'FASTRTPS_DEFAULT_PROFILES_FILE': 'PROFILE', 'ROS_LOCALHOST_ONLY': '1'}, True),
    ({'FASTRTPS_DEFAULT_PROFILES_FILE': '', 'ROS_LOCALHOST_ONLY': '1'}, True),  # empty: none
    ({'FASTRTPS_DEFAULT_PROFILES_FILE': 'PROFILE/../fastdds-loopback.xml'}, True),  # the same
    ({'FASTRTPS_DEFAULT_PROFILES_FILE': '/home/me/my_profile.xml', 'ROS_LOCALHOST_ONLY': '1'},
     False),
    ({'BLADE_OSC_DDS': 'network', 'ROS_LOCALHOST_ONLY': '1'}, False),
    # The newer Fast DDS name for one's own profile counts too (it was overwritten).
    ({'FASTDDS_DEFAULT_PROFILES_FILE': '/home/me/my_profile.xml'}, False),
])
def test_use_loopback_profile_overrides_what_would_leave_loopback(user, applied):
    """Every executable calls it before rclpy starts: whatever the user's shell
    holds, the nodes use the profile on Fast DDS, unless told otherwise."""
    from blade_osc.dds import OVERRIDING, PROFILE, use_loopback_profile
    environ = {key: value.replace('PROFILE', str(PROFILE)) for key, value in user.items()}
    assert use_loopback_profile(environ) is applied
    if not applied:
        assert environ == user  # the user's choice, untouched
        return
    assert environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(PROFILE)
    assert environ['FASTDDS_DEFAULT_PROFILES_FILE'] == str(PROFILE)
    assert environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    assert environ['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    assert not set(OVERRIDING) & set(environ)


@pytest.mark.parametrize('module', ['sim_node', 'monitor_node', 'governor_node', 'player_node',
                                    'record_node'])
def test_an_executable_module_takes_fast_dds_before_rclpy_is_imported(module):
    """rcl checks RMW_IMPLEMENTATION when rclpy is imported (exit 102 if that rmw is
    not the one loaded; on a full install with it present, the node would run on it,
    away from the loopback profile): sim_node and monitor_node imported rclpy before
    they called use_loopback_profile(), and exited 102 under rmw_cyclonedds_cpp."""
    environ = dict(os.environ, RMW_IMPLEMENTATION='rmw_cyclonedds_cpp')
    script = (f'import os, blade_osc.{module}, rclpy; '
              "print(os.environ['RMW_IMPLEMENTATION'], rclpy.get_rmw_implementation_identifier())")
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            env=environ, timeout=60, cwd=REPO)
    assert result.returncode == 0, (result.returncode, result.stderr[-2000:])
    assert result.stdout.split() == ['rmw_fastrtps_cpp', 'rmw_fastrtps_cpp'], result.stdout
    # Not silently: the user's shell said otherwise.
    assert "RMW_IMPLEMENTATION=rmw_fastrtps_cpp (was 'rmw_cyclonedds_cpp')" in result.stderr, \
        result.stderr[-2000:]


def test_overrides_names_what_the_user_had_set():
    from blade_osc.dds import overrides
    assert overrides({}) == []
    assert overrides({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
                      'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}) == []
    assert overrides({'ROS_LOCALHOST_ONLY': '1', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}) == [
        "ROS_LOCALHOST_ONLY (was '1')",
        "ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (was 'SUBNET')"]


DISCOVERY_SCRIPT = """
import sys, time
from blade_osc.dds import use_loopback_profile
use_loopback_profile()
import rclpy
index, count = int(sys.argv[1]), int(sys.argv[2])
rclpy.init()
node = rclpy.create_node(f'discovery_probe_{index}')
deadline, seen = time.monotonic() + 20.0, 0
print('up', flush=True)
while time.monotonic() < deadline and seen < count:
    rclpy.spin_once(node, timeout_sec=0.1)
    seen = sum(name.startswith('discovery_probe_') for name in node.get_node_names())
print(seen, flush=True)
time.sleep(float(sys.argv[3]))  # stay up while the others look
node.destroy_node()
rclpy.shutdown()
"""


def test_seven_processes_on_the_profile_all_discover_each_other(assert_loopback_only):
    """The initial peer 127.0.0.1 has no port: Fast DDS announces to the ports of
    participant ids 0 .. maxInitialPeersRange - 1. At its default 4, two of six
    processes started together found nobody, and four of eight; the profile sets 32."""
    count = 7
    processes = [subprocess.Popen([sys.executable, '-c', DISCOVERY_SCRIPT, str(i), str(count),
                                   '8'], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, cwd=REPO) for i in range(count)]
    try:
        for process in processes:
            assert process.stdout.readline().strip() == 'up', process.stderr.read()[-2000:]
        assert assert_loopback_only([p.pid for p in processes])
        seen = [int(process.stdout.readline()) for process in processes]
        assert seen == [count] * count, seen
    finally:
        for process in processes:
            process.kill()
            process.wait()


def test_package_profile_in_use_is_the_package_profile_by_its_real_path():
    from blade_osc.dds import PROFILE, package_profile_in_use, use_loopback_profile
    assert package_profile_in_use({'FASTRTPS_DEFAULT_PROFILES_FILE': str(PROFILE)})
    assert package_profile_in_use(
        {'FASTRTPS_DEFAULT_PROFILES_FILE': f'{PROFILE.parent}/../dds/{PROFILE.name}'})
    for other in ({}, {'FASTRTPS_DEFAULT_PROFILES_FILE': ''},
                  {'FASTRTPS_DEFAULT_PROFILES_FILE': '/home/me/my_profile.xml'}):
        assert not package_profile_in_use(other), other
    environ = {}
    use_loopback_profile(environ)
    assert package_profile_in_use(environ)
    network = {'BLADE_OSC_DDS': 'network'}
    use_loopback_profile(network)
    assert not package_profile_in_use(network)


def test_session_environment_is_loopback():
    assert os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(conftest.LOOPBACK_PROFILE)
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    assert os.environ['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    assert 1 <= int(os.environ['ROS_DOMAIN_ID']) <= 100
    assert 'ROS_LOCALHOST_ONLY' not in os.environ


# --------------------------------------------------------------------------
# assert_loopback_only itself.

def _fake_proc(root: Path, pid: int, udp: str = '', udp6: str = '') -> Path:
    header = '  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt' \
             '   uid  timeout inode ref pointer drops\n'
    (root / str(pid) / 'fd').mkdir(parents=True)
    (root / str(pid) / 'net').mkdir()
    (root / str(pid) / 'stat').write_text(f'{pid} (fake node) S 1 1 1 0 -1\n')
    (root / str(pid) / 'net' / 'udp').write_text(header + udp)
    (root / str(pid) / 'net' / 'udp6').write_text(header + udp6)
    return root


def _udp_line(local: str, inode: int) -> str:
    return (f'  1: {local} 00000000:0000 07 00000000:00000000 00:00000000 00000000'
            f'     0        0 {inode} 2 0000000000000000 0\n')


def test_loopback_helper_flags_wildcard_and_lan_binds(tmp_path):
    proc = _fake_proc(tmp_path, 4242,
                      udp=_udp_line('0100007F:1B58', 11) + _udp_line('00000000:1CE8', 12)
                      + _udp_line('0202000A:B67B', 13),
                      udp6=_udp_line('00000000000000000000000000000000:1CE9', 14)
                      + _udp_line('00000000000000000000000001000000:1CEA', 15))
    for fd, inode in enumerate((11, 12, 13, 14, 15), start=3):
        os.symlink(f'socket:[{inode}]', proc / '4242' / 'fd' / str(fd))
    sockets = conftest.udp_sockets([4242], proc=proc)
    assert [str(s) for s in sockets] == [
        'pid 4242 fd 3: 127.0.0.1:7000', 'pid 4242 fd 4: 0.0.0.0:7400',
        'pid 4242 fd 5: 10.0.2.2:46715', 'pid 4242 fd 6: [::]:7401',
        'pid 4242 fd 7: [::1]:7402']
    with pytest.raises(AssertionError) as failure:
        conftest.assert_loopback_only([4242], proc=proc)
    message = str(failure.value)
    assert '0.0.0.0:7400' in message and '10.0.2.2:46715' in message
    assert '[::]:7401' in message and '[::1]:7402' in message
    assert '127.0.0.1:7000' not in message


def test_loopback_helper_fails_for_a_dead_process(tmp_path):
    with pytest.raises(AssertionError, match='not running'):
        conftest.assert_loopback_only([999999999], proc=tmp_path)


def test_loopback_helper_sees_a_real_socket_and_children(assert_loopback_only):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as own:
        own.bind(('127.0.0.1', 0))
        port = own.getsockname()[1]
        child = subprocess.Popen(
            [sys.executable, '-c', textwrap.dedent('''
                import socket, sys
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind(('127.0.0.2', 0))
                print(s.getsockname()[1], flush=True)
                sys.stdin.read()
            ''')], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            child_port = int(child.stdout.readline())
            found = assert_loopback_only([os.getpid()])
            assert any(s.port == port and s.pid == os.getpid() for s in found), found
            assert any(s.port == child_port and s.pid == child.pid for s in found), found
            assert not any(s.pid == child.pid for s in
                           assert_loopback_only([os.getpid()], include_children=False))
        finally:
            child.stdin.close()
            child.wait(timeout=30)


NODE = textwrap.dedent('''
    import sys, time
    import rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node('loopback_probe')
    publisher = node.create_publisher(String, 'loopback_probe', 10)
    subscription = node.create_subscription(String, 'loopback_probe', lambda m: None, 10)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        publisher.publish(String(data='x'))
        rclpy.spin_once(node, timeout_sec=0.05)
    print('ready', flush=True)
    sys.stdin.read()
    node.destroy_node()
    rclpy.shutdown()
''')


def test_rclpy_node_with_the_profile_binds_loopback_only(assert_loopback_only):
    """The hard rule, end to end: a bare rclpy node in this session's environment."""
    if importlib.util.find_spec('rclpy') is None:
        pytest.skip('rclpy is not installed (pip install -r requirements.txt)')
    node = subprocess.Popen([sys.executable, '-c', NODE], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([node.stdout], [], [], 60)
        line = node.stdout.readline() if ready else ''
        if line.strip() != 'ready':
            node.kill()
            pytest.fail(f'the probe node did not start:\n{node.communicate()[1][-3000:]}')
        found = assert_loopback_only([node.pid])
        assert found, 'the node bound no UDP socket: did DDS start?'
        if shutil.which('ss'):  # cross-check the /proc reader against iproute2
            listing = subprocess.run(['ss', '-uanpH'], capture_output=True, text=True,
                                     timeout=30).stdout
            ours = {f'{s.address}:{s.port}' for s in found}
            theirs = {line.split()[3] for line in listing.splitlines()
                      if f'pid={node.pid},' in line}
            assert ours == theirs, (ours, theirs)
    finally:
        node.stdin.close()
        try:
            node.wait(timeout=30)
        except subprocess.TimeoutExpired:
            node.kill()
            node.wait()
    assert node.returncode == 0, node.stderr.read()[-3000:]
