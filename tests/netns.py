"""Test hosts on one machine: Linux network namespaces joined by veth pairs (docs/hosts.md "Test
hosts").

    with Lab() as lab:                                   # or the ``lab`` fixture of tests/recorder/test_hosts.py
        rig, router = lab.host("rig"), lab.host("router")
        link = lab.link(rig, router)                     # 10.77.1.1 (router side) <-> 10.77.1.2 (rig)
        proc = rig.teleop("stream", "a.mcap", "--connect", f"tls/{link.address(router)}:7447", ...)
        link.down(); ...; link.up()                      # an outage (tc netem is not available here)

Each host is a namespace with its own loopback and one veth device per link, so traffic stays
inside the namespaces. Namespace names carry this process's pid and a random part
(``teleop-<pid>-<hex>-<host>``): parallel runs never collide, and the namespaces of a run that
was killed are deleted by the next :class:`Lab` (their pid is gone). :meth:`Lab.close` ends the
processes the lab started, then any other process still inside its namespaces (they can only
be this lab's), and deletes the namespaces, also after a failure.

:func:`unavailable` says why namespaces cannot be made here (not root, no ``ip``, no
CAP_SYS_ADMIN), or None. No pytest in this module: ``bench/net.py`` uses it too.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PREFIX = "teleop-"
#: Each link is a /24 of its own: 10.77.<n>.1 on the first host given, .2 on the second.
SUBNET = "10.77.{n}.{host}"
DEVICE = "l{n}"  # a link's device name inside each of its two hosts (unique per host, <= 15 chars)
COMMAND_TIMEOUT_S = 30


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S, check=check)


def unavailable() -> str | None:
    """Why test hosts cannot be made on this machine, or None when they can."""
    if sys.platform != "linux":
        return f"network namespaces need Linux (this is {sys.platform})"
    if shutil.which("ip") is None:
        return "no `ip` command (install iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    probe = f"{PREFIX}{os.getpid()}-probe{secrets.token_hex(2)}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip() or made.returncode}"
    _ip("netns", "del", probe, check=False)
    return None


def sweep_stale() -> list[str]:
    """Delete the namespaces left by labs whose process is gone; their names."""
    listed = _ip("netns", "list", check=False).stdout.split("\n")
    gone = []
    for line in listed:
        name = line.split(" ", 1)[0]
        if not name.startswith(PREFIX):
            continue
        pid = name[len(PREFIX):].split("-", 1)[0]
        if pid.isdigit() and not Path(f"/proc/{pid}").exists():
            _kill_inside(name)
            _ip("netns", "del", name, check=False)
            gone.append(name)
    return gone


def _kill_inside(namespace: str) -> None:
    """SIGKILL every process still in ``namespace`` (one this lab created: they are its own)."""
    pids = _ip("netns", "pids", namespace, check=False).stdout.split()
    for pid in pids:
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass


class Process:
    """A process running in a host: its ``popen``, and its output files (read them any time)."""

    def __init__(self, host: Host, argv: list[str], log_dir: Path, name: str, env: dict | None) -> None:
        self.host = host
        self.argv = argv
        self.name = name
        self.stdout_path = log_dir / f"{name}.out"
        self.stderr_path = log_dir / f"{name}.err"
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            self.popen = subprocess.Popen(["ip", "netns", "exec", host.namespace, *argv], stdout=out, stderr=err,
                                          stdin=subprocess.DEVNULL, env=env, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def poll(self) -> int | None:
        return self.popen.poll()

    def send(self, signum: int) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signum)

    def wait(self, timeout: float) -> int:
        """The exit code; raises TimeoutError naming the process and its stderr's tail."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"{self.name} on {self.host.name} still running after {timeout:g} s; "
                               f"stderr: {self.stderr()[-2000:]}") from None

    def stop(self, timeout: float = 30.0, signum: int = signal.SIGTERM) -> int:
        """Send ``signum`` and wait for the exit code."""
        self.send(signum)
        return self.wait(timeout)

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(COMMAND_TIMEOUT_S)

    def __repr__(self) -> str:
        return f"<{self.name} on {self.host.name}: pid {self.pid}, rc {self.popen.poll()}>"


class Host:
    """One test host: a network namespace. ``run`` / ``teleop`` start processes inside it."""

    def __init__(self, lab: Lab, name: str, namespace: str) -> None:
        self.lab = lab
        self.name = name
        self.namespace = namespace
        self._started = 0

    def run(self, *argv: str, name: str | None = None, env: dict | None = None) -> Process:
        """Start ``argv`` in this host; stdout and stderr go to files in the lab's log directory."""
        self._started += 1
        process = Process(self, list(argv), self.lab.log_dir, f"{self.name}-{name or Path(argv[0]).name}-{self._started}", env)
        self.lab.processes.append(process)
        return process

    def python(self, *args: str, name: str | None = None, env: dict | None = None) -> Process:
        """``sys.executable ARGS`` in this host."""
        return self.run(sys.executable, *args, name=name or "python", env=env)

    def teleop(self, verb: str, *args: str, name: str | None = None, env: dict | None = None) -> Process:
        """``sys.executable -m teleop_aog VERB ARGS`` in this host."""
        return self.run(sys.executable, "-m", "teleop_aog", verb, *args, name=name or verb, env=env)

    def teleop_run(self, verb: str, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        """Run a teleop verb in this host to its end; its CompletedProcess (text output)."""
        return subprocess.run(["ip", "netns", "exec", self.namespace, sys.executable, "-m", "teleop_aog", verb, *args],
                              capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)

    def sysctl(self, key: str, value: str) -> None:
        """Set a kernel setting of this host's network namespace (``net.ipv4.tcp_retries2``)."""
        path = "/proc/sys/" + key.replace(".", "/")
        subprocess.run(["ip", "netns", "exec", self.namespace, sys.executable, "-c",
                        f"open({path!r}, 'w').write({value!r})"], check=True, capture_output=True, timeout=COMMAND_TIMEOUT_S)

    def __repr__(self) -> str:
        return f"<host {self.name} ({self.namespace})>"


class Link:
    """A veth pair between two hosts: device ``l<n>`` in each, 10.77.<n>.1 on ``a``, .2 on ``b``."""

    def __init__(self, a: Host, b: Host, n: int) -> None:
        self.a, self.b, self.n = a, b, n
        self.device = DEVICE.format(n=n)
        _ip("-n", a.namespace, "link", "add", self.device, "type", "veth", "peer", "name", self.device, "netns", b.namespace)
        for i, host in enumerate((a, b), start=1):
            _ip("-n", host.namespace, "addr", "add", f"{SUBNET.format(n=n, host=i)}/24", "dev", self.device)
        self.up()

    def address(self, host: Host) -> str:
        """``host``'s address on this link."""
        if host is self.a:
            return SUBNET.format(n=self.n, host=1)
        if host is self.b:
            return SUBNET.format(n=self.n, host=2)
        raise ValueError(f"{host} is not on link {self.n} ({self.a.name} - {self.b.name})")

    def down(self) -> None:
        """Cut the link: both ends down (what each side sees when Wi-Fi drops)."""
        for host in (self.a, self.b):
            _ip("-n", host.namespace, "link", "set", self.device, "down")

    def up(self) -> None:
        for host in (self.a, self.b):
            _ip("-n", host.namespace, "link", "set", self.device, "up")

    def __repr__(self) -> str:
        return f"<link {self.n}: {self.a.name} {self.address(self.a)} - {self.b.name} {self.address(self.b)}>"


class Lab:
    """Test hosts and the links between them; a context manager that always cleans up.

    ``log_dir`` holds every process's stdout and stderr (default: a temporary directory).
    """

    def __init__(self, log_dir: Path | None = None) -> None:
        sweep_stale()
        self.run_id = f"{PREFIX}{os.getpid()}-{secrets.token_hex(3)}"
        self._own_log_dir = log_dir is None
        self.log_dir = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="netns-logs-"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.hosts: dict[str, Host] = {}
        self.links: list[Link] = []
        self.processes: list[Process] = []

    def host(self, name: str) -> Host:
        """A new host (namespace ``<run id>-<name>``) with its loopback up."""
        if name in self.hosts:
            raise ValueError(f"host {name} exists")
        namespace = f"{self.run_id}-{name}"
        _ip("netns", "add", namespace)
        self.hosts[name] = host = Host(self, name, namespace)
        _ip("-n", namespace, "link", "set", "lo", "up")
        return host

    def link(self, a: Host, b: Host) -> Link:
        """A veth pair between ``a`` and ``b``, up."""
        link = Link(a, b, len(self.links) + 1)
        self.links.append(link)
        return link

    def star(self, hub: str, *leaves: str) -> dict[str, Link]:
        """Hosts ``hub`` and ``leaves``, each leaf linked to the hub; leaf name -> its link."""
        centre = self.host(hub)
        return {leaf: self.link(centre, self.host(leaf)) for leaf in leaves}

    def close(self) -> None:
        """End the lab's processes (SIGTERM, then SIGKILL), whatever else runs in its hosts, and
        delete its namespaces."""
        for process in self.processes:
            process.send(signal.SIGTERM)
        deadline = time.monotonic() + 10
        for process in self.processes:
            try:
                process.popen.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
        for host in self.hosts.values():
            _kill_inside(host.namespace)
            _ip("netns", "del", host.namespace, check=False)
        if self._own_log_dir:
            shutil.rmtree(self.log_dir, ignore_errors=True)

    def __enter__(self) -> Lab:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def wait_for(condition, timeout: float, what: str, interval: float = 0.05):
    """Poll ``condition()`` until it returns something true (returned) or ``timeout`` passes
    (TimeoutError naming ``what``)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)
