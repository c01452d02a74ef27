"""SimProcess: run the simulated controller as a subprocess on a loopback address of its own.

    with SimProcess("xMate3") as sim:
        robot = Robot(sim.address, sim.port, ...)      # TCP + UDP to the simulator
        sim.control.set_external_force([0, 0, -30, 0, 0, 0])

A random 127.0.0.x (2..254) and a random free port are chosen unless given, so parallel test runs
never collide; states stream to `client` (default 127.0.0.1 on the same port number, like the
vendor's 1337/1337; bind your UDP socket to that address, not 0.0.0.0, when the numbers are equal).
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rci_driver.sim.control import SimControl

_ROOT = Path(__file__).resolve().parents[2]  # the folder holding the rci_driver package


def _free(kind: int, address: str, port: int) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind((address, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def pick_endpoint(client_host: str = "127.0.0.1", rng: random.Random | None = None
                  ) -> tuple[str, int]:
    """A random loopback address 127.0.0.x and a port P with TCP P, UDP P and TCP P+1 free there,
    and UDP P free on client_host."""
    rng = rng or random.SystemRandom()
    for _ in range(200):
        address = f"127.0.0.{rng.randint(2, 254)}"
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.bind((address, 0))
            port = s.getsockname()[1]
        finally:
            s.close()
        if port >= 65535:
            continue
        if (_free(socket.SOCK_DGRAM, address, port) and _free(socket.SOCK_STREAM, address, port + 1)
                and _free(socket.SOCK_DGRAM, client_host, port)):
            return address, port
    raise RuntimeError("no free loopback address/port found for the simulator")


class SimProcess:
    """The simulator in a subprocess; a context manager. Keep this API stable: other tests use it.

    Attributes once started: address, port (TCP and UDP), control_port, client_address,
    client_port, control (SimControl), pid. `output()` returns what the simulator printed.
    """

    def __init__(self, model: str = "xMatePro7", address: str | None = None,
                 port: int | None = None, client: tuple[str, int] | None = None,
                 loss_threshold: int = 20, extra_args=(), rt_priority: int | None = None,
                 startup_timeout: float = 10.0, command_policy: str | None = None) -> None:
        self.model = model
        self._auto = address is None or port is None
        self._address, self._port = address, port
        self._client = client
        self.loss_threshold = loss_threshold
        self.extra_args = tuple(str(a) for a in extra_args)
        self.rt_priority = rt_priority
        self.command_policy = command_policy  # None: the simulator's default (arrival)
        self.startup_timeout = startup_timeout
        self.address = self.port = self.control_port = None
        self.client_address = self.client_port = None
        self.control: SimControl | None = None
        self._proc: subprocess.Popen | None = None
        self._log = None
        self._last_output = ""

    # -- life --------------------------------------------------------------------------------

    def __enter__(self) -> SimProcess:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc else None

    def start(self) -> SimProcess:
        attempts = 3 if self._auto else 1
        for attempt in range(attempts):
            try:
                self._launch()
                return self
            except RuntimeError:
                self.stop()
                if attempt == attempts - 1 or "cannot bind" not in self._last_output:
                    raise
        return self

    def _launch(self) -> None:
        client_host = self._client[0] if self._client else "127.0.0.1"
        if self._auto:
            address, port = pick_endpoint(client_host)
            address = self._address or address
            port = self._port or port
        else:
            address, port = self._address, self._port
        client = self._client or (client_host, port)
        self.address, self.port, self.control_port = address, port, port + 1
        self.client_address, self.client_port = client[0], int(client[1])
        args = [sys.executable, "-m", "rci_driver.sim", "--model", self.model,
                "--address", address, "--port", str(port), "--control-port", str(port + 1),
                "--client", f"{client[0]}:{client[1]}",
                "--loss-threshold", str(self.loss_threshold), "--parent-pid", str(os.getpid())]
        if self.rt_priority is not None:
            args += ["--rt-priority", str(self.rt_priority)]
        if self.command_policy is not None:
            args += ["--command-policy", self.command_policy]
        args += list(self.extra_args)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        self._log = tempfile.TemporaryFile()
        self._last_output = ""
        self._proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=self._log,
                                      stderr=subprocess.STDOUT, env=env)
        self.control = SimControl(address, port + 1, timeout=2.0)
        deadline = time.monotonic() + self.startup_timeout
        while True:
            rc = self._proc.poll()
            if rc is not None:
                self._last_output = self.output()
                raise RuntimeError(f"simulator exited with status {rc} during start-up:\n"
                                   f"{self._last_output}")
            try:
                if self.control.ping() == self._proc.pid:
                    return
                self.control.close()  # another simulator answered on that port: wait for ours
            except OSError:
                pass
            if time.monotonic() > deadline:
                self._last_output = self.output()
                raise RuntimeError(f"simulator did not answer on its control port "
                                   f"{address}:{port + 1} within {self.startup_timeout} s:\n"
                                   f"{self._last_output}")
            time.sleep(0.05)

    def output(self) -> str:
        """Everything the simulator printed so far (start-up line, warnings, errors)."""
        if self._log is None:
            return self._last_output
        self._log.flush()
        pos = self._log.tell()
        self._log.seek(0)
        text = self._log.read().decode(errors="replace")
        self._log.seek(pos)
        return text

    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after `timeout`; returns the exit status."""
        if self.control is not None:
            self.control.close()
        proc, rc = self._proc, None
        if proc is not None:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout)
            rc = proc.returncode
            self._last_output = self.output()
        if self._log is not None:
            self._log.close()
            self._log = None
        self._proc = None
        return rc
