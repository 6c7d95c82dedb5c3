"""scripts/bootstrap.sh on a fresh Debian: python3.11 without python3.11-venv.

Debian's `python3.11 -m venv` then fails and says why on stdout; the script
must see that, install python3.11-venv with apt-get and try again. Here a
stand-in python3.11 fails that way until a stand-in apt-get "installs" the
package, and a stand-in sudo runs its command as is, so nothing real is
installed whoever runs the test.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEBIAN_MESSAGE = ('The virtual environment was not created successfully because ensurepip is '
                  'not available.  On Debian/Ubuntu systems, you need to install the '
                  'python3-venv package using the following command.')


def stand_ins(tmp_path: Path) -> Path:
    bin_dir = tmp_path / 'bin'
    bin_dir.mkdir()
    scripts = {
        'python3.11': f'''#!/bin/sh
if [ "$1" = "-m" ] && [ "$2" = "venv" ] && [ ! -e "{tmp_path}/installed" ]; then
    echo "{DEBIAN_MESSAGE}"
    echo "    apt install python3.11-venv"
    exit 1
fi
exec "{sys.executable}" "$@"
''',
        'apt-get': f'''#!/bin/sh
echo "$*" >> "{tmp_path}/apt.log"
case "$*" in *install*) touch "{tmp_path}/installed" ;; esac
''',
        'sudo': '''#!/bin/sh
[ "$1" = "-n" ] && shift
exec "$@"
''',
    }
    for name, text in scripts.items():
        path = bin_dir / name
        path.write_text(text)
        path.chmod(0o755)
    return bin_dir


def test_a_missing_python3_11_venv_is_installed_with_apt_get(tmp_path):
    bin_dir = stand_ins(tmp_path)
    venv = tmp_path / 'venv'
    env = dict(os.environ, PATH=f'{bin_dir}:{os.environ["PATH"]}', BLADE_OSC_VENV=str(venv))
    result = subprocess.run(
        ['bash', '-c',
         f'source "{REPO}/scripts/bootstrap.sh" && make_venv "{bin_dir}/python3.11"'],
        env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert 'lack of ensurepip: apt-get install python3.11-venv' in result.stderr
    calls = (tmp_path / 'apt.log').read_text().splitlines()
    assert calls == ['update -qq', 'install -y -qq python3.11-venv'], calls
    assert (venv / 'bin' / 'python').exists()


def test_without_apt_get_the_message_says_what_to_install(tmp_path):
    bin_dir = stand_ins(tmp_path)
    (bin_dir / 'apt-get').unlink()
    # Only the stand-ins and what bash itself needs: no apt-get anywhere.
    tools = tmp_path / 'tools'
    tools.mkdir()
    for tool in ('mktemp', 'rm', 'grep', 'cat', 'id', 'sha256sum', 'cut', 'printf', 'flock',
                 'dirname'):
        found = subprocess.run(['bash', '-c', f'command -v {tool}'], capture_output=True,
                               text=True).stdout.strip()
        if found:
            (tools / tool).symlink_to(found)
    env = dict(os.environ, PATH=f'{bin_dir}:{tools}', BLADE_OSC_VENV=str(tmp_path / 'venv'))
    result = subprocess.run(
        ['/bin/bash', '-c',
         f'source "{REPO}/scripts/bootstrap.sh" && make_venv "{bin_dir}/python3.11"'],
        env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 1
    assert DEBIAN_MESSAGE in result.stderr  # Debian's own hint, shown
    assert 'install python3.11-venv' in result.stderr
    assert not (tmp_path / 'venv').exists()
