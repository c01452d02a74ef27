"""The package shell: metadata, the venv install, a colcon build as a ROS 2 Jazzy user would run
it, and DDS staying on loopback with config/dds/fastdds_loopback.xml."""

from __future__ import annotations

import functools
import ipaddress
import os
import select
import shutil
import socket
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path

import pytest
from helpers import REPO

VENV = Path(sys.prefix)
PYVER = f"python{sys.version_info.major}.{sys.version_info.minor}"
EXECUTABLES = {
    "sim": "rci_driver.sim.__main__",
    "driver": "rci_driver.node.__main__",
    "replay": "rci_driver.tools.replay",
    "report": "rci_driver.tools.report",
    "bringup": "rci_driver.tools.bringup",
}
EXEC_DEPENDS = {
    "rclpy", "std_msgs", "sensor_msgs", "geometry_msgs", "std_srvs", "diagnostic_msgs",
    "trajectory_msgs", "action_msgs", "rci_msgs", "control_msgs",
}


def module_exists(module: str) -> bool:
    """Whether the module's source file is in the tree (others write some of them later)."""
    rel = Path(*module.split("."))
    return (REPO / rel.with_suffix(".py")).is_file() or (REPO / rel / "__init__.py").is_file()


def existing_executables() -> list[str]:
    return [exe for exe, module in EXECUTABLES.items() if module_exists(module)]


# -- metadata and the venv install ----------------------------------------------------------------


def test_package_xml():
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "rci_driver"
    assert root.findtext("export/build_type") == "ament_python"
    assert EXEC_DEPENDS <= {e.text for e in root.findall("exec_depend")}
    assert root.findtext("version") == declared_setup()["version"]


def test_setup_cfg_puts_scripts_where_ros2_run_looks():
    text = (REPO / "setup.cfg").read_text()
    assert "script_dir=$base/lib/rci_driver" in text
    assert "install_scripts=$base/lib/rci_driver" in text


def declared_setup() -> dict:
    """The keyword arguments setup.py passes to setuptools.setup()."""
    import runpy

    import setuptools

    captured: dict = {}
    original = setuptools.setup
    setuptools.setup = lambda **kwargs: captured.update(kwargs)
    try:
        runpy.run_path(str(REPO / "setup.py"))
    finally:
        setuptools.setup = original
    return captured


def _entry_points(lines: list[str]) -> set[tuple[str, str]]:
    return {tuple(part.strip() for part in line.split("=", 1)) for line in lines}


def test_setup_declares_executables_and_plugin_group():
    eps = declared_setup()["entry_points"]
    assert dict(_entry_points(eps["console_scripts"])) == {
        exe: f"{module}:main" for exe, module in EXECUTABLES.items()
    }
    assert "rci_driver.controllers" in eps


def test_venv_install_is_current():
    """`make setup` installed this tree's rci_driver (editable) with the declared entry points."""
    dist = metadata.distribution("rci_driver")
    assert dist.version == ET.parse(REPO / "package.xml").getroot().findtext("version")
    installed = {(ep.group, ep.name, ep.value) for ep in dist.entry_points}
    declared = {(group, name, value) for group, lines in declared_setup()["entry_points"].items()
                for name, value in _entry_points(lines)}
    assert installed == declared, "entry points differ from setup.py: run `make setup`"
    import rci_driver

    assert Path(rci_driver.__file__).resolve().parent == REPO / "rci_driver"


def test_ament_index_finds_rci_driver():
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory("rci_driver"))
    assert (share / "package.xml").is_file()
    assert (share / "config" / "robots" / "common.yaml").is_file()


@functools.cache
def no_network() -> list[str]:
    """A command prefix giving an empty network namespace, where this machine allows one.

    `--help` checks run in it: an executable that ignored --help (the driver does: it connects to
    its default robot address) could then reach no address at all, let alone a non-loopback one.
    """
    try:
        ok = subprocess.run(["unshare", "--net", "true"], capture_output=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return []
    return ["unshare", "--net"] if ok.returncode == 0 else []


def test_venv_console_scripts_exist():
    for exe in ["sim", *existing_executables()]:
        assert os.access(VENV / "bin" / exe, os.X_OK), f"{VENV / 'bin' / exe}: run `make setup`"


@pytest.mark.skipif(not module_exists("rci_driver.sim.__main__"), reason="rci_driver.sim not yet")
def test_venv_sim_help_starts():
    out = subprocess.run([*no_network(), str(VENV / "bin" / "sim"), "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "usage" in out.stdout.lower()


# -- colcon, as on a full Jazzy install ------------------------------------------------------------


def _copy_sources(dst: Path) -> None:
    """The repository's sources, mtimes kept (so CMake rebuilds only what changed)."""
    if dst.exists():
        shutil.rmtree(dst)
    skip = shutil.ignore_patterns(".*", "__pycache__", "*.egg-info", "build", "install", "log",
                                  "recordings", "*.pyc")
    shutil.copytree(REPO, dst, ignore=skip, copy_function=shutil.copy2)


@pytest.fixture(scope="module")
def colcon_install(ros_environment) -> Path:
    """Build both packages with colcon; the workspace lives in the venv so reruns are incremental.

    colcon stops descending at the first package it finds, so rci_msgs (inside the root package)
    is named as a second base path, as the README tells Jazzy users.
    """
    ws = VENV / "colcon-test"
    src = ws / "src" / "rci_driver"
    _copy_sources(src)
    env = dict(ros_environment)
    env.update(
        PATH=f"{VENV / 'bin'}{os.pathsep}{env.get('PATH', '')}",
        VIRTUAL_ENV=str(VENV),
        AMENT_PREFIX_PATH=str(VENV),
        CMAKE_PREFIX_PATH=str(VENV),
    )
    cmd = [str(VENV / "bin" / "colcon"), "--log-base", str(ws / "log"), "build",
           "--base-paths", str(src), str(src / "rci_msgs"),
           "--build-base", str(ws / "build"), "--install-base", str(ws / "install"),
           "--event-handlers", "console_stderr-", "desktop_notification-"]
    t0 = time.monotonic()
    out = subprocess.run(cmd, env=env, cwd=ws, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, f"colcon build failed:\n{out.stdout[-4000:]}\n{out.stderr[-4000:]}"
    print(f"colcon build: {time.monotonic() - t0:.1f} s")
    return ws / "install"


def _installed_env(install: Path, base: dict[str, str]) -> dict[str, str]:
    """What sourcing install/setup.bash would give a process (for the parts we use)."""
    env = dict(base)
    sites = [install / pkg / "lib" / PYVER / "site-packages" for pkg in ("rci_driver", "rci_msgs")]
    env["PYTHONPATH"] = os.pathsep.join(map(str, sites))
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(
        [str(install / "rci_driver"), str(install / "rci_msgs"), str(VENV)])
    env["LD_LIBRARY_PATH"] = os.pathsep.join(
        [str(install / "rci_msgs" / "lib"), env.get("LD_LIBRARY_PATH", "")])
    env.pop("RCI_DRIVER_CONFIG", None)
    return env


@pytest.mark.colcon
def test_colcon_installs_executables_where_ros2_run_looks(colcon_install):
    lib = colcon_install / "rci_driver" / "lib" / "rci_driver"
    for exe in ["sim", *existing_executables()]:
        assert os.access(lib / exe, os.X_OK), f"{lib / exe} missing or not executable"


@pytest.mark.colcon
def test_colcon_installs_data_files(colcon_install):
    prefix = colcon_install / "rci_driver"
    share = prefix / "share" / "rci_driver"
    index = prefix / "share" / "ament_index" / "resource_index" / "packages"
    assert (index / "rci_driver").is_file()
    assert (share / "package.xml").is_file()
    in_tree = {p.relative_to(REPO / "config") for p in (REPO / "config").rglob("*") if p.is_file()}
    installed = {p.relative_to(share / "config") for p in (share / "config").rglob("*")
                 if p.is_file()}
    assert in_tree <= installed


@pytest.mark.colcon
def test_colcon_installed_package_runs_from_install(colcon_install, ros_environment):
    env = _installed_env(colcon_install, ros_environment)
    code = ("import rci_driver, rci_msgs, rci_driver.spec as s; "
            "from ament_index_python.packages import get_package_share_directory as share; "
            "s.config_dir(); print(rci_driver.__file__, rci_msgs.__file__, share('rci_driver'))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=60, cwd=colcon_install)
    assert out.returncode == 0, out.stderr
    driver_file, msgs_file, share = out.stdout.split()
    assert Path(driver_file).is_relative_to(colcon_install / "rci_driver")
    assert Path(msgs_file).is_relative_to(colcon_install / "rci_msgs")
    assert Path(share) == colcon_install / "rci_driver" / "share" / "rci_driver"


@pytest.mark.colcon
@pytest.mark.skipif(not module_exists("rci_driver.sim.__main__"), reason="rci_driver.sim not yet")
def test_colcon_sim_help_starts(colcon_install, ros_environment):
    env = _installed_env(colcon_install, ros_environment)
    exe = colcon_install / "rci_driver" / "lib" / "rci_driver" / "sim"
    out = subprocess.run([*no_network(), sys.executable, str(exe), "--help"], env=env,
                         capture_output=True, text=True, timeout=60, cwd=colcon_install)
    assert out.returncode == 0, out.stderr
    assert "usage" in out.stdout.lower()


@pytest.mark.colcon
def test_colcon_installs_rci_msgs(colcon_install, ros_environment):
    prefix = colcon_install / "rci_msgs"
    assert (prefix / "share" / "rci_msgs" / "msg" / "RobotState.msg").is_file()
    assert (prefix / "share" / "rci_msgs" / "action" / "MoveJoints.action").is_file()
    assert (prefix / "lib" / PYVER / "site-packages" / "rci_msgs" / "msg" / "__init__.py").is_file()
    env = _installed_env(colcon_install, ros_environment)
    code = ("import rci_msgs.msg as m, rci_msgs.srv as s, rci_msgs.action as a; "
            "from rclpy.serialization import serialize_message as ser; "
            "print(m.__file__, len(ser(m.RobotState(q=[0.5] * 7))), s.SetLoad.Request().mass, "
            "a.MoveJoints.Goal().speed_factor)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=60, cwd=colcon_install)
    assert out.returncode == 0, out.stderr
    msg_file, size, *_ = out.stdout.split()
    assert Path(msg_file).is_relative_to(prefix) and int(size) > 7 * 8


# -- DDS stays on loopback -------------------------------------------------------------------------

TALKER = """
import rclpy, sys
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("rci_loopback_talker")
pub = node.create_publisher(String, "rci_loopback_check", 10)
node.create_timer(0.05, lambda: pub.publish(String(data="hello")))
print("ready", flush=True)
rclpy.spin(node)
"""

LISTENER = """
import rclpy, sys
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("rci_loopback_listener")
node.create_subscription(String, "rci_loopback_check",
                         lambda m: print("got", m.data, flush=True), 10)
rclpy.spin(node)
"""


def _sockets(pid: int) -> list[tuple[str, str, int]]:
    """(protocol, local address, port) of every inet socket the process holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = []
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[9] not in inodes:
                continue
            hex_ip, hex_port = cols[1].split(":")
            raw = bytes.fromhex(hex_ip)
            # /proc prints each 32-bit word in host (little-endian) order
            raw = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
            found.append((proto, str(ipaddress.ip_address(raw)), int(hex_port, 16)))
    return found


def test_socket_listing_reads_addresses_and_ports():
    """_sockets() decodes /proc's hex (checked on sockets of this process: nothing is sent)."""
    from helpers import loopback_address

    address = loopback_address()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as anywhere, \
            socket.socket(socket.AF_INET, socket.SOCK_STREAM) as t:
        u.bind((address, 0))
        anywhere.bind(("0.0.0.0", 0))
        t.bind((address, 0))
        t.listen(1)
        socks = _sockets(os.getpid())
        assert ("udp", address, u.getsockname()[1]) in socks
        assert ("udp", "0.0.0.0", anywhere.getsockname()[1]) in socks
        assert ("tcp", address, t.getsockname()[1]) in socks


def _readline(proc: subprocess.Popen, timeout: float) -> str:
    """The process's next stdout line, or '' when none comes within `timeout` seconds."""
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    return proc.stdout.readline().strip() if ready else ""


def test_dds_stays_on_loopback(ros_environment):
    """A talker and a listener in two processes exchange messages, and neither holds a socket
    on any address outside 127.0.0.0/8 (0.0.0.0 included)."""
    procs = [subprocess.Popen([sys.executable, "-c", code], env=ros_environment, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for code in (TALKER, LISTENER)]
    try:
        talker, listener = procs
        assert _readline(talker, 30) == "ready"
        line = _readline(listener, 30)
        assert line == "got hello", f"listener heard nothing over the loopback profile ({line!r})"
        loopback = ipaddress.ip_network("127.0.0.0/8")
        for proc in procs:
            socks = _sockets(proc.pid)
            assert any(proto == "udp" for proto, _, _ in socks), socks
            outside = [s for s in socks if s[0].endswith("6")
                       or ipaddress.ip_address(s[1]) not in loopback]
            assert not outside, f"sockets outside loopback: {outside}"
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
