"""Every code block of README.md and docs/*.md is run, so that an example can never again fail
for a reader as it is written.

- ```python blocks run as written, each in a fresh interpreter, with what they expect around
  them: a simulator on the address they name (the Python API example, twice in a row: the first
  run must leave the controller idle for the second), or the driver node (the rclpy example).
- ```sh blocks: every command line is in SHELL below, either run here (a server is started,
  must say it is up, and must exit 0 on Ctrl-C) or skipped with the reason it cannot run here.
  A new command in the docs fails `test_every_shell_command_is_classified` until it is added.
- ```text, ```yaml, ```toml blocks and blocks without a language are not code (API synopses,
  file snippets).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import REPO, poll_until, ros_env

DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.M | re.S)
PYTHON = "python"
SHELL_LANGS = ("sh", "bash", "console", "shell")
NOT_CODE = ("", "text", "yaml", "toml", "xml", "cmake", "json")


def blocks(lang: tuple[str, ...] | str):
    """(where, code) of every block whose language is in `lang`."""
    langs = (lang,) if isinstance(lang, str) else lang
    out = []
    for doc in DOCS:
        text = doc.read_text()
        for m in FENCE.finditer(text):
            if m.group(1) in langs:
                line = text.count("\n", 0, m.start()) + 1
                out.append((f"{doc.relative_to(REPO)}:{line}", m.group(2)))
    return out


def shell_commands() -> list[tuple[str, str]]:
    """(where, command) of every command line of the shell blocks (comments stripped)."""
    out = []
    for where, code in blocks(SHELL_LANGS):
        for line in code.replace("\\\n", " ").splitlines():  # continuation lines joined
            cmd = line.split(" #")[0].strip() if not line.lstrip().startswith("#") else ""
            if cmd:
                out.append((where, cmd))
    return out


# -- shell commands: run, or skipped with why ------------------------------------------------------
SERVER = "server"  # started, must print `ready`, then SIGINT must end it cleanly
SKIP_ROS2 = "needs the ros2 command line (a full ROS 2 install; the PyPI wheels do not ship it)"
SHELL: dict[str, tuple[str, str]] = {
    # command prefix: (how, a ready line for servers, or the reason to skip)
    "make run": ("run", "the session is recorded in"),
    "make test": ("skip", "the test suite itself"),
    "cd ~/ws && colcon build": ("skip", "needs a sourced ROS 2 Jazzy install "
                                        "(test_package.py builds the package with colcon)"),
    "source install/setup.bash": ("skip", "needs a sourced ROS 2 Jazzy install"),
    "ros2 ": ("skip", SKIP_ROS2),
    "python -m rci_driver.node --ros-args --params-file my_driver.yaml":
        (SERVER, "rci_driver ready"),
    ".venv/bin/python -m rci_driver.sim": (SERVER, "rci_driver.sim:"),
    ".venv/bin/python bench/": ("skip", "a benchmark (minutes of timing; run it by hand)"),
}


def classify(cmd: str) -> tuple[str, str] | None:
    for prefix in sorted(SHELL, key=len, reverse=True):
        if cmd.startswith(prefix):
            return SHELL[prefix]
    return None


def test_every_shell_command_is_classified():
    unknown = [(w, c) for w, c in shell_commands() if classify(c) is None]
    assert not unknown, f"shell commands in the docs with no entry in SHELL: {unknown}"


def test_every_block_has_a_known_language():
    known = (PYTHON, *SHELL_LANGS, *NOT_CODE)
    odd = [(w, lang) for doc in DOCS for w, lang in _languages(doc) if lang not in known]
    assert not odd, odd


def _languages(doc: Path):
    text = doc.read_text()
    for m in FENCE.finditer(text):
        yield f"{doc.relative_to(REPO)}:{text.count(chr(10), 0, m.start()) + 1}", m.group(1)


def _env() -> dict[str, str]:
    env = ros_env()
    env["PYTHONPATH"] = str(REPO)
    return env


def _python(code: str, env: dict[str, str], cwd: Path, timeout: float = 180.0):
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=cwd, capture_output=True,
                         text=True, timeout=timeout)
    assert out.returncode == 0, f"exit {out.returncode}\n{out.stdout}\n{out.stderr}"
    return out


def _endpoint(code: str) -> tuple[str, int, str, int] | None:
    """The simulator a Python API example expects: Robot("A", PORT, local_address="L",
    local_port=LP)."""
    m = re.search(r'Robot\("([\d.]+)", (\d+), local_address="([\d.]+)", local_port=(\d+)', code)
    return None if m is None else (m.group(1), int(m.group(2)), m.group(3), int(m.group(4)))


PY_BLOCKS = blocks(PYTHON)


@pytest.mark.parametrize("where,code", PY_BLOCKS, ids=[w for w, _ in PY_BLOCKS])
def test_python_block_runs(where, code, tmp_path):
    env = _env()
    if "rclpy.init(" in code:
        from node_harness import start_rig

        rig = start_rig("xMatePro7", plugins=False)
        try:
            env["ROS_DOMAIN_ID"] = rig.env["ROS_DOMAIN_ID"]
            out = _python(code, env, tmp_path)
        finally:
            assert rig.stop() == 0, rig.output()
        assert "True" in out.stdout, out.stdout  # the example prints the service's success
        return
    endpoint = _endpoint(code)
    if endpoint is None:
        _python(code, env, tmp_path)
        return
    from rci_driver.sim import SimProcess

    address, port, client, client_port = endpoint
    with SimProcess("xMatePro7", address, port, client=(client, client_port)) as sim:
        _python(code, env, tmp_path)
        # the first run left the controller idle: the same program runs again
        assert sim.control.status()["robot_mode"] != "MOVE"
        _python(code, env, tmp_path)


SH = [(w, c) for w, c in shell_commands() if (classify(c) or ("skip",))[0] != "skip"]


@pytest.mark.parametrize("where,cmd", SH, ids=[f"{w} {c[:40]}" for w, c in SH])
def test_shell_command_runs(where, cmd, tmp_path):
    how, ready = classify(cmd)
    env = _env()
    if cmd.startswith("python "):
        cmd = f"{sys.executable} {cmd[len('python '):]}"
    if "my_driver.yaml" in cmd:  # the user's copy of config/driver.yaml
        shutil.copy(REPO / "config" / "driver.yaml", tmp_path / "my_driver.yaml")
        cmd = cmd.replace("my_driver.yaml", str(tmp_path / "my_driver.yaml"))
    cwd = tmp_path if "my_driver.yaml" in cmd else REPO
    if how == "run":
        out = subprocess.run(cmd, shell=True, env=env, cwd=cwd, capture_output=True, text=True,
                             timeout=300)
        text = out.stdout + out.stderr
        assert out.returncode == 0, text[-4000:]
        assert ready in text, text[-4000:]
        assert "Traceback" not in text and "Failed to publish" not in text, text[-4000:]
        return
    log = tmp_path / "out.log"
    with open(log, "w") as f:
        proc = subprocess.Popen(cmd, shell=True, env=env, cwd=cwd, stdout=f,
                                stderr=subprocess.STDOUT, start_new_session=True)
    try:
        def up() -> bool:
            text = log.read_text()
            assert ready in text or proc.poll() is None, f"exited {proc.returncode}: {text[-3000:]}"
            return ready in text

        poll_until(up, 60.0, f"{ready!r} in the output", interval=0.1,
                   detail=lambda: log.read_text()[-3000:])
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            rc = proc.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            rc = proc.wait(5)
    text = log.read_text()
    # a clean end on Ctrl-C: status 0, or death by the SIGINT itself (Python re-raises it)
    assert rc in (0, -signal.SIGINT, 128 + signal.SIGINT), f"exit {rc} after Ctrl-C: {text[-3000:]}"
    assert "Traceback" not in text and "Failed to publish" not in text, text[-3000:]
