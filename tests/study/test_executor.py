"""Where the study's jobs run (study/executor.py): a tiny study (scene A, 2 replications x 1
demonstration x 1 trial on a 20-node cloth, so it runs in seconds) gives the same results in
this process, on a local Dask cluster, on a cluster of a scheduler and a worker started on
loopback, and across two test hosts (tests/netns.py) over mutual TLS; the address rules (plain
tcp beyond loopback refused, bad and unreachable addresses: exit 2, one line); the progress
bar on a real terminal."""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import netns
import pytest

from teleop_aog.study.errors import StudyError
from teleop_aog.study.executor import ClusterAddress, ExecutorConfig, Progress, parse_address, security_for

#: The smallest study with demonstrations, learning and robot trials (the 20-node cloth at
#: 60 Hz ends each trial early, the same way wherever it runs).
_TINY = ("--scenes", "A", "--replications", "2", "--demos", "1", "--trials", "1", "--ablation-trials", "0",
         "--no-generalization", "--nodes", "20", "--sim-hz", "60", "--quiet")
#: Further parts of a study, off where this teleop has them.
_EXTRAS_OFF = ("--no-mechanism", "--no-oracle", "--no-control")


def _tiny() -> tuple[str, ...]:
    from teleop_aog.verbs import study as verb

    parser = argparse.ArgumentParser()
    verb.add_arguments(parser)
    unknown = parser.parse_known_args(["--out", "o", *_EXTRAS_OFF])[1]
    return _TINY + tuple(flag for flag in _EXTRAS_OFF if flag not in unknown)


TINY = _tiny()
TIMEOUT_S = 300
#: Worker processes must be able to start learning's own process pool.
WORKER_ENV = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}


def _config(*argv):
    from teleop_aog.verbs import study as verb

    parser = argparse.ArgumentParser()
    verb.add_arguments(parser)
    args = parser.parse_args(list(map(str, argv)))
    return verb.config_from_args(args), verb.executor_from_args(args)


def _comparable(results_json: Path) -> dict:
    """A results.json without what may differ between executors: times and the worker count."""
    doc = json.loads(Path(results_json).read_text())
    doc.pop("timing")
    doc["config"].pop("workers")
    for row in doc["trials"] + doc["generalization"]:
        row.pop("wall_s")
    return doc


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny study run in this process (``--workers 1``): its comparable results."""
    from teleop_aog.study.experiment import run_study

    out = tmp_path_factory.mktemp("in_process")
    run_study(*_config(*TINY, "--workers", "1", "--out", out))
    doc = _comparable(out / "results.json")
    assert len(doc["trials"]) == 2 and len(doc["models"]) == 2 and all(m["virtual"]["actions"] > 0 for m in doc["models"])
    return doc


def test_a_local_cluster_gives_the_in_process_results(reference, tmp_path):
    from teleop_aog.study.executor import JobPool
    from teleop_aog.study.experiment import run_study

    cfg, executor = _config(*TINY, "--workers", "2", "--out", tmp_path)
    assert executor == ExecutorConfig() and cfg.workers == 2  # the default executor: a local cluster
    with JobPool(2) as pool:
        assert pool.cluster is not None and pool.client.scheduler.address.startswith("tls://127.0.0.1:")
        assert len(pool.client.scheduler_info()["workers"]) == 2
    run_study(cfg, executor)
    assert _comparable(tmp_path / "results.json") == reference


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(module: str, *args, env=None, log: Path) -> subprocess.Popen:
    with open(log, "wb") as f:
        return subprocess.Popen([sys.executable, "-m", f"distributed.cli.{module}", *map(str, args)], stdout=f,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env, start_new_session=True)


def _wait_for_file(path: Path, timeout: float = 60) -> dict:
    deadline = time.monotonic() + timeout
    while not path.exists() or not path.read_text().strip():
        if time.monotonic() > deadline:
            pytest.fail(f"no {path} after {timeout} s")
        time.sleep(0.1)
    time.sleep(0.2)
    return json.loads(path.read_text())


@pytest.mark.slow
def test_cluster_on_loopback_gives_the_in_process_results(reference, tmp_path, teleop):
    port = _free_port()
    scheduler_file = tmp_path / "scheduler.json"
    procs = [_dask("dask_scheduler", "--host", "127.0.0.1", "--port", port, "--no-dashboard", "--scheduler-file", scheduler_file,
                   log=tmp_path / "scheduler.log")]
    try:
        address = _wait_for_file(scheduler_file)["address"]
        assert address == f"tcp://127.0.0.1:{port}"
        procs.append(_dask("dask_worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                           env=WORKER_ENV, log=tmp_path / "worker.log"))
        done = teleop("study", *TINY, "--cluster", address, "--out", tmp_path / "out", timeout=TIMEOUT_S)
        assert done.returncode == 0, done.stderr[-2000:] + (tmp_path / "worker.log").read_text()[-2000:]
        assert _comparable(tmp_path / "out" / "results.json") == reference
        # a worker of two threads would run two simulations in one process: refused, one line
        procs.append(_dask("dask_worker", address, "--host", "127.0.0.1", "--nthreads", "2", "--nworkers", "1", "--no-dashboard",
                           env=WORKER_ENV, log=tmp_path / "worker2.log"))
        deadline = time.monotonic() + 60
        while "nthreads 2" not in (tmp_path / "worker2.log").read_text() and "Registered to" not in (tmp_path / "worker2.log").read_text():
            assert time.monotonic() < deadline, (tmp_path / "worker2.log").read_text()
            time.sleep(0.2)
        refused = teleop.main("study", *TINY, "--cluster", address, "--out", tmp_path / "out2")
        assert refused.returncode == 2 and "runs 2 threads; start each worker with --nthreads 1" in refused.stderr, refused.stderr
        assert len(refused.stderr.strip().splitlines()) == 1
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.mark.parametrize("address, message", [
    ("tcp://10.77.200.1:8786", "--cluster tcp://10.77.200.1:8786: beyond loopback the cluster must be encrypted and authenticated: "
                               "use tls://10.77.200.1:8786"),
    ("10.77.200.1", "beyond loopback the cluster must be encrypted"),  # plain tcp by default
    ("udp://127.0.0.1:8786", "unknown scheme 'udp'"),
    ("tcp://127.0.0.1:http", "port 'http' is not a number"),
    ("tcp://127.0.0.1:70000", "port 70000 out of range"),
    ("tls://127.0.0.1:8786", "no such file (make the certificates with `teleop certs"),  # no certificates in --certs
])
def test_bad_cluster_addresses_are_exit_2_one_line(tmp_path, teleop, address, message):
    done = teleop.main("study", *TINY, "--cluster", address, "--certs", tmp_path / "no-certs", "--out", tmp_path / "o")
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_an_unreachable_scheduler_is_exit_2_one_line(tmp_path, teleop):
    port = _free_port()  # nothing listens there
    done = teleop.main("study", *TINY, "--cluster", f"tcp://127.0.0.1:{port}", "--cluster-timeout", "2", "--out", tmp_path / "o")
    assert done.returncode == 2, done.stderr
    assert f"--cluster tcp://127.0.0.1:{port}: cannot reach the scheduler" in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_addresses_parse_and_plain_tcp_beyond_loopback_needs_insecure():
    assert parse_address("tls://10.0.0.5:9000") == ClusterAddress("tls", "10.0.0.5", 9000)
    assert parse_address("localhost") == ClusterAddress("tcp", "localhost", 8786)
    assert parse_address("tcp://[::1]:8786") == ClusterAddress("tcp", "::1", 8786) and parse_address("[::1]:1").loopback
    assert parse_address("tls://[fd00::5]:8786").url == "tls://[fd00::5]:8786"
    assert parse_address("tcp://127.0.0.2:1").loopback and not parse_address("tcp://scheduler.lab:1").loopback
    with pytest.raises(StudyError, match="beyond loopback"):
        security_for(parse_address("tcp://192.0.2.7:8786"), ExecutorConfig())
    assert not security_for(parse_address("tcp://192.0.2.7:8786"), ExecutorConfig(insecure=True)).require_encryption
    assert not security_for(parse_address("tcp://127.0.0.1:8786"), ExecutorConfig()).require_encryption


def _read_all(leader: int) -> str:
    """Everything written to a pseudo-terminal, up to its closed end (EIO); closes ``leader``."""
    screen = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:
            break
        if not chunk:
            break
        screen += chunk
    os.close(leader)
    return screen.decode()


def test_progress_is_a_bar_on_a_terminal_and_lines_otherwise(tmp_path):
    import pty

    leader, follower = pty.openpty()
    with open(follower, "w", closefd=True) as tty:
        bar = Progress(4, what="trials", stream=tty)
        for i in range(4):
            bar.update(f"job {i}")
    screen = _read_all(leader)
    assert screen.count("\r\x1b[K") == 5 and screen.endswith("\n") and screen.count("\n") == 1  # redrawn in place
    assert screen.startswith("\r\x1b[Ktrials [--------------------] 0/4   0%  elapsed 0:00, eta ?")  # before the first job
    assert "trials [#####---------------] 1/4  25%" in screen and "trials [####################] 4/4 100%" in screen
    assert "eta 0:00  job 3" in screen
    leader, follower = pty.openpty()  # between jobs on a cluster the clock runs on, the ETA counts down
    with open(follower, "w", closefd=True) as tty:
        ticking = Progress(2, what="trials", stream=tty)
        ticking.tick(0.05)
        ticking.update("first")
        time.sleep(0.5)
        ticking.close()
    ticks = _read_all(leader)
    assert ticks.count("1/2  50%") >= 3, ticks  # redrawn while the second job runs
    with open(tmp_path / "log", "w") as log:
        lines = Progress(2, what="demonstrations", stream=log)
        lines.update("r0 A")
        lines.update("r1 A")
    text = (tmp_path / "log").read_text().splitlines()
    assert [t.split("  ")[0] for t in text] == ["demonstrations: 1/2 r0 A", "demonstrations: 2/2 r1 A"]
    assert all("elapsed 0:00, eta 0:00" in t for t in text)


# -- two test hosts, mutual TLS --------------------------------------------------------------


@pytest.mark.slow
def test_cluster_across_two_hosts_over_mutual_tls(reference, tmp_path, teleop):
    reason = netns.unavailable()
    if reason is not None:
        pytest.skip(f"test hosts unavailable: {reason}")
    certs = tmp_path / "certs"
    teleop("certs", "--dir", certs, "--names", "scheduler,worker,study", timeout=60, check=0)
    tls = lambda name: ("--tls-ca-file", certs / "ca.pem", "--tls-cert", certs / f"{name}.pem",  # noqa: E731
                        "--tls-key", certs / f"{name}.key")
    with netns.Lab(tmp_path / "logs") as lab:
        head, node = lab.host("head"), lab.host("node")
        link = lab.link(head, node)
        address = f"tls://{link.address(head)}:8786"
        scheduler = head.python("-m", "distributed.cli.dask_scheduler", "--host", link.address(head), "--port", "8786",
                                "--protocol", "tls", "--no-dashboard", *map(str, tls("scheduler")), name="scheduler")
        worker = node.python("-m", "distributed.cli.dask_worker", address, "--host", link.address(node), "--nthreads", "1",
                             "--nworkers", "1", "--no-dashboard", *map(str, tls("worker")), name="worker", env=WORKER_ENV)
        # the study, on the scheduler's host, reaches it by its link address: TLS is required there
        done = head.teleop_run("study", *TINY, "--cluster", address, "--certs", str(certs), "--out", str(tmp_path / "out"),
                               timeout=TIMEOUT_S)
        assert done.returncode == 0, done.stderr[-2000:] + worker.stderr()[-2000:] + scheduler.stderr()[-2000:]
        assert _comparable(tmp_path / "out" / "results.json") == reference
        # without a certificate of the lab's CA the scheduler cannot be reached
        plain = head.teleop_run("study", *TINY, "--cluster", address.replace("tls://", "tcp://"), "--insecure",
                                "--cluster-timeout", "3", "--out", str(tmp_path / "out2"), timeout=60)
        assert plain.returncode == 2 and "cannot reach the scheduler" in plain.stderr, plain.stderr
        assert len(plain.stderr.strip().splitlines()) == 2  # the --insecure warning and the error


def test_the_code_digest_covers_every_package():
    import tomllib

    from teleop_aog.study import executor

    packages = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    assert list(executor._PACKAGES) == packages
    assert len(executor.code_digest()) == 16 and executor.probe_worker([], None, None)["digest"] == executor.code_digest()
