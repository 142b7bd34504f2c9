"""Where and how the study's jobs run (docs/study.md "Running on a cluster"): :class:`JobPool`,
which maps a job function over jobs in job order, and :class:`Progress`, its progress bar.

The jobs are plain dataclasses handed to top-level functions (:mod:`study.experiment`'s
``run_synth``, ``run_learn``, ``run_trial``); each job's result depends on the job alone, so
the same jobs give the same results wherever they run. They run:

- in this process, for ``workers`` 1 and no cluster;
- by default on a **local Dask cluster**: ``workers`` worker processes of one thread each
  (``distributed.LocalCluster``), its scheduler on loopback, every connection TLS with a
  certificate made for this run alone (``Security.temporary``), so no other process on the
  machine can hand it work;
- with ``--cluster ADDRESS``, on the workers of an existing Dask cluster
  (:class:`ExecutorConfig`). Beyond loopback its address must be ``tls://``, with mutual
  TLS under the lab's CA (:mod:`recorder.certs`, the identity ``--tls-name`` in ``--certs``);
  plain ``tcp://`` off loopback is refused unless ``--insecure``.

The jobs name files (the demonstrations folder, ``model.json`` files, the figures): on a
cluster every worker must see the study's ``--out`` (and ``--from``) at the same path, a
shared filesystem. Before the first job :func:`check_workers` asks every worker to read a
token the study wrote there, and to run the same code (:func:`code_digest`), one thread per
worker and non-daemonic processes (learning starts a process pool of its own); any worker
that fails is a :class:`StudyError` naming it and the fix.

Workers load pybullet once before their first job (:class:`_StudyWorker`). The workers of a
local cluster die with the process that started them (:func:`utils.child_process.die_with_parent`).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import logging
import multiprocessing
import os
import secrets
import sys
import threading
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from teleop_aog.study.errors import StudyError
from teleop_aog.utils.ports import is_loopback

#: Dask's default scheduler port, for an address given without one.
DEFAULT_PORT = 8786
SCHEMES = ("tcp", "tls")
#: What the workers' code digest covers beside teleop_aog's own files: the libraries whose
#: version can change a job's numbers.
DIGEST_DISTRIBUTIONS = ("numpy", "scipy", "pybullet", "ruckig", "nltk", "mcap", "matplotlib", "distributed")
#: How a local cluster runs: non-daemonic workers, as learning starts a process pool of its own
#: (``learner.learn.load_episodes``); none of what costs CPU between jobs and serves nothing
#: here: Dask's statistical profiler (a running job's stack every 10 ms), work stealing (the
#: jobs are handed out one per worker already), the system monitor's half-second samples
#: for a dashboard nobody opens (docs/study.md "What the local cluster costs").
LOCAL_CONFIG = {"distributed.worker.daemon": False, "distributed.worker.profile.enabled": False,
                "distributed.scheduler.work-stealing": False, "distributed.admin.system-monitor.interval": "5s"}
#: The packages of teleop_aog (pyproject's [tool.setuptools] packages).
_PACKAGES = ("teleop_aog", "teleop_aog.verbs", "teleop_aog.utils", "teleop_aog.recorder", "teleop_aog.rig",
             "teleop_aog.learner", "teleop_aog.robot", "teleop_aog.fixtures", "teleop_aog.viewer", "teleop_aog.replay",
             "teleop_aog.study", "teleop_aog.export")


@dataclass(frozen=True)
class ExecutorConfig:
    """Where the jobs run: ``cluster`` an existing Dask scheduler's address (``tls://host:port``,
    ``tcp://host:port`` or ``host:port``, plain tcp), None for this machine; ``certs_dir`` and
    ``tls_name`` this client's identity for ``tls://`` (default ``recorder.certs.default_certs_dir()``,
    ``study``); ``insecure`` allows plain tcp beyond loopback; ``timeout_s`` how long to wait
    for the scheduler and its first worker."""

    cluster: str | None = None
    certs_dir: Path | None = None
    tls_name: str = "study"
    insecure: bool = False
    timeout_s: float = 30.0


# -- progress ------------------------------------------------------------------------------


class Progress:
    """Progress of one stage's jobs on stderr: on a terminal a bar redrawn in place
    (``demonstrations [#####---------------]  3/12  25%  elapsed 1:02, eta 3:06  r0 C: ...``),
    otherwise a line per finished job (``demonstrations: 3/12 r0 C: ...  elapsed 1:02, eta 3:06``);
    silent when ``quiet``. The ETA is the mean time per finished job times the jobs left.
    :meth:`tick` keeps a terminal's bar's clock running between jobs (:class:`JobPool` on a
    cluster), counting the ETA down from the last job's."""

    BAR = 20

    def __init__(self, total: int, quiet: bool = False, what: str = "study", stream=None):
        self.total, self.done, self.quiet, self.what = total, 0, quiet, what
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = self.t_last = time.perf_counter()
        self.tty = self.stream.isatty()
        self.last = ""
        self._lock = threading.Lock()
        self._ticker: threading.Event | None = None
        if self.tty and not quiet and total:  # the empty bar, before the first job ends
            self._draw(end="")

    def eta_s(self, elapsed: float) -> float:
        return elapsed / self.done * (self.total - self.done) if self.done else float("nan")

    def line(self, what: str, elapsed: float, eta: float | None = None) -> str:
        """The text shown after a job ``what`` finished, ``elapsed`` s into the stage."""
        times = f"elapsed {_mmss(elapsed)}, eta {_mmss(self.eta_s(elapsed) if eta is None else eta)}"
        if not self.tty:
            return f"{self.what}: {self.done}/{self.total} {what}  {times}"
        filled = round(self.BAR * self.done / max(1, self.total))
        bar = "#" * filled + "-" * (self.BAR - filled)
        return f"{self.what} [{bar}] {self.done:>{len(str(self.total))}}/{self.total} {100 * self.done // max(1, self.total):3d}%  {times}  {what}"

    def _draw(self, end: str, now: float | None = None) -> None:
        now = time.perf_counter() if now is None else now
        eta = None if not self.done or now == self.t_last else max(0.0, self.eta_s(self.t_last - self.t0) - (now - self.t_last))
        line = self.line(self.last, now - self.t0, eta)
        if self.tty:
            width = _terminal_width(self.stream)
            line = "\r\x1b[K" + (line[:width - 1] if width else line)
        print(line, end=end, file=self.stream, flush=True)

    def update(self, what: str) -> None:
        with self._lock:
            self.done += 1
            self.t_last, self.last = time.perf_counter(), what
            if not self.quiet:
                self._draw("\n" if (not self.tty or self.done == self.total) else "", self.t_last)

    def tick(self, interval_s: float = 1.0) -> None:
        """Redraw a terminal's bar every ``interval_s`` (a thread) until :meth:`close`."""
        if not self.tty or self.quiet or self._ticker is not None:
            return
        self._ticker = stop = threading.Event()

        def run() -> None:
            while not stop.wait(interval_s):
                with self._lock:
                    if self.done < self.total:
                        self._draw("")

        threading.Thread(target=run, name="study-progress", daemon=True).start()

    def close(self) -> None:
        if self._ticker is not None:
            self._ticker.set()


def _mmss(seconds: float) -> str:
    if seconds != seconds:  # nothing finished yet
        return "?"
    return f"{int(seconds // 60)}:{int(seconds % 60):02d}"


def _terminal_width(stream) -> int | None:
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (OSError, ValueError, AttributeError):
        return None


# -- the cluster's address -----------------------------------------------------------------


@dataclass(frozen=True)
class ClusterAddress:
    """A scheduler's address, parsed: ``scheme`` tcp or tls, ``host``, ``port``."""

    scheme: str
    host: str
    port: int

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)


def parse_address(address: str) -> ClusterAddress:
    """``tls://host:port``, ``tcp://host:port``, ``host:port`` or ``host`` (tcp, port 8786;
    IPv6 in brackets); StudyError naming the address if it is none of those."""
    scheme, sep, rest = address.strip().partition("://")
    if not sep:
        scheme, rest = "tcp", address.strip()
    if scheme not in SCHEMES:
        raise StudyError(f"--cluster {address}: unknown scheme {scheme!r}; expected tls://HOST:PORT (or tcp://HOST:PORT on loopback)")
    if rest.startswith("["):
        host, _, tail = rest[1:].partition("]")
        port_text = tail[1:] if tail.startswith(":") else ("" if not tail else None)
    else:
        host, sep, port_text = rest.rpartition(":") if ":" in rest else (rest, "", "")
    if port_text is None or not host or "/" in host or "/" in (port_text or ""):
        raise StudyError(f"--cluster {address}: not a scheduler address; expected tls://HOST:PORT")
    try:
        port = int(port_text) if port_text else DEFAULT_PORT
    except ValueError:
        raise StudyError(f"--cluster {address}: port {port_text!r} is not a number") from None
    if not 0 < port < 65536:
        raise StudyError(f"--cluster {address}: port {port} out of range")
    return ClusterAddress(scheme, host, port)


def security_for(address: ClusterAddress, config: ExecutorConfig):
    """The ``distributed.Security`` a client of ``address`` connects with: mutual TLS with the
    identity ``config.tls_name`` for ``tls://``; none for plain tcp on loopback, or beyond it
    with ``insecure`` (else StudyError: plain traffic off loopback is refused)."""
    from distributed import Security

    if address.scheme == "tls":
        from teleop_aog.recorder.certs import Identity, default_certs_dir

        identity = Identity.load(config.certs_dir or default_certs_dir(), config.tls_name)
        return Security(tls_ca_file=str(identity.ca), tls_client_cert=str(identity.certificate),
                        tls_client_key=str(identity.key), require_encryption=True)
    if not address.loopback and not config.insecure:
        raise StudyError(f"--cluster {address.url}: beyond loopback the cluster must be encrypted and authenticated: use "
                         f"tls://{address.url.partition('://')[2]} with certificates from `teleop certs` "
                         "(or --insecure to allow plain traffic)")
    return Security()


# -- workers -------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 (16 hex digits) of teleop_aog's installed files (.py and .json) and of the
    versions of Python and :data:`DIGEST_DISTRIBUTIONS`: two processes with the same digest
    run the same jobs the same way."""
    h = hashlib.sha256(sys.version.encode())
    for name in DIGEST_DISTRIBUTIONS:
        try:
            h.update(f"{name}={importlib.metadata.version(name)};".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{name}=none;".encode())
    for package in _PACKAGES:
        spec = importlib.util.find_spec(package)
        for root in (spec.submodule_search_locations or []) if spec else []:
            files = sorted(p for p in Path(root).iterdir() if p.suffix in (".py", ".json") and p.is_file())
            for path in files:
                h.update(f"{package}/{path.name}\0".encode())
                h.update(path.read_bytes())
    return h.hexdigest()[:16]


def probe_worker(paths: list[str], token_file: str | None, token: str | None) -> dict:
    """What :func:`check_workers` needs to know of one worker (run on it): its code digest,
    whether its process is daemonic, which of ``paths`` it cannot see as directories, and
    whether ``token_file`` holds ``token`` there."""
    missing = [p for p in paths if not os.path.isdir(p)]
    seen = None
    if token_file is not None:
        try:
            seen = Path(token_file).read_text() == token
        except OSError:
            seen = False
    return {"digest": code_digest(), "daemon": multiprocessing.current_process().daemon, "missing": missing,
            "token": seen, "host": os.uname().nodename}


def check_workers(client, shared: tuple[Path, ...], address: str) -> int:
    """Check every worker of ``client``'s cluster can run the study's jobs (module docstring);
    the number of workers. StudyError naming the first worker that cannot and why."""
    info = client.scheduler_info()["workers"]
    threads = {w: d.get("nthreads", 1) for w, d in info.items() if d.get("nthreads", 1) != 1}
    if threads:
        worker, n = next(iter(threads.items()))
        raise StudyError(f"--cluster {address}: worker {worker} runs {n} threads; start each worker with --nthreads 1 "
                         "(every job drives a pybullet simulation of its own: run more worker processes instead)")
    shared = tuple(Path(p).resolve() for p in shared)
    token, token_file = secrets.token_hex(16), None
    if shared:
        token_file = shared[0] / f".cluster-check-{token[:8]}"
        token_file.write_text(token)
    try:
        answers = client.run(probe_worker, [str(p) for p in shared], None if token_file is None else str(token_file), token)
    except Exception as exc:  # noqa: BLE001 - a worker without teleop-aog cannot even unpickle the probe
        raise StudyError(f"--cluster {address}: a worker cannot run teleop-aog's code ({_reason(exc)}): install the same "
                         "teleop-aog on every worker") from None
    finally:
        if token_file is not None:
            token_file.unlink(missing_ok=True)
    mine = code_digest()
    for worker, answer in sorted(answers.items()):
        where = f"--cluster {address}: worker {worker} (host {answer['host']})"
        if answer["digest"] != mine:
            raise StudyError(f"{where} runs other code (digest {answer['digest']}, here {mine}): install the same "
                             "teleop-aog and libraries on every worker")
        if answer["missing"] or answer["token"] is False:
            lost = answer["missing"][0] if answer["missing"] else str(shared[0])
            raise StudyError(f"{where} cannot see {lost} as this machine does: --out (and --from) must be a shared "
                             "directory at the same path on every worker (docs/study.md \"Running on a cluster\")")
        if answer["daemon"]:
            raise StudyError(f"{where} is a daemonic process, which cannot start learning's process pool: start workers "
                             "with DASK_DISTRIBUTED__WORKER__DAEMON=False in their environment")
    return len(answers)


def _init_worker() -> None:
    """Load pybullet in a worker, once, before its first job."""
    # The module, not pybullet itself: importing robot.sim imports pybullet with its build
    # banner silenced, which would otherwise land in the study's output.
    import teleop_aog.robot.sim  # noqa: F401


def _worker_plugin(parent_pid: int | None):
    """A ``distributed.WorkerPlugin`` that prepares every worker, present and future: dies with
    ``parent_pid`` (a local cluster's owner; None: a cluster of its own), then loads pybullet."""
    from distributed import WorkerPlugin

    class _StudyWorker(WorkerPlugin):
        name = "teleop-study"

        def __init__(self, parent_pid):
            self.parent_pid = parent_pid

        def setup(self, worker):
            if self.parent_pid is not None:
                from teleop_aog.utils.child_process import die_with_parent

                die_with_parent(self.parent_pid)
            _init_worker()

    return _StudyWorker(parent_pid)


# -- the pool ------------------------------------------------------------------------------


class JobPool:
    """Maps a job function over jobs, results in the jobs' order, with a progress update per
    finished job: in this process (``workers`` 1, no cluster), on a local Dask cluster of
    ``workers`` processes (the default), or on the cluster at ``executor.cluster``. ``shared``:
    the directories the jobs read and write (the study's ``--out`` and ``--from``), which every
    worker of a cluster must see. A context manager: leaving it stops a local cluster and
    disconnects from a remote one."""

    def __init__(self, workers: int, executor: ExecutorConfig = ExecutorConfig(), shared: tuple[Path, ...] = ()):
        self.workers, self.executor, self.shared = workers, executor, tuple(shared)
        self.client = self.cluster = None
        self.description = "in this process"
        if executor.cluster is not None:
            self.address = parse_address(executor.cluster)
            self.security = security_for(self.address, executor)

    def __enter__(self) -> JobPool:
        try:
            if self.executor.cluster is not None:
                self._connect()
            elif self.workers > 1:
                self._start_local()
        except BaseException:
            self.__exit__()
            raise
        return self

    def _start_local(self) -> None:
        import dask
        from distributed import Client, LocalCluster, Security

        dask.config.set(LOCAL_CONFIG)
        self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                    scheduler_port=0, security=Security.temporary(),
                                    # its HTTP endpoints (health, metrics) on loopback too, on a free port
                                    dashboard_address="127.0.0.1:0",
                                    # no memory limit, as before: the nanny's 100 ms memory polls cost CPU too
                                    memory_limit=0, silence_logs=logging.ERROR)
        self.client = Client(self.cluster)
        self.client.register_plugin(_worker_plugin(os.getpid()))
        self.description = f"a local Dask cluster of {self.workers} worker(s)"

    def _connect(self) -> None:
        from distributed import Client

        url = self.address.url
        if self.address.scheme == "tcp" and not self.address.loopback:
            print(f"teleop: warning: --insecure: the study's jobs and results cross {url} neither encrypted nor "
                  "authenticated", file=sys.stderr, flush=True)
        logging.getLogger("distributed").setLevel(logging.ERROR)  # failures reach the user as one StudyError line
        try:
            self.client = Client(url, security=self.security, timeout=self.executor.timeout_s)
        except (OSError, TimeoutError, ValueError) as exc:
            raise StudyError(f"--cluster {url}: cannot reach the scheduler: {_reason(exc)}") from None
        try:
            self.client.wait_for_workers(1, timeout=self.executor.timeout_s)
        except (OSError, TimeoutError) as exc:
            raise StudyError(f"--cluster {url}: no worker joined the scheduler within {self.executor.timeout_s:g} s "
                             f"({_reason(exc)})") from None
        n = check_workers(self.client, self.shared, url)
        self.client.register_plugin(_worker_plugin(None))
        self.description = f"the cluster at {url} ({n} worker(s))"

    def __exit__(self, *exc) -> None:
        for part in (self.client, self.cluster):
            if part is not None:
                try:
                    part.close()
                except Exception:  # noqa: BLE001 - closing a cluster that already went away
                    pass
        self.client = self.cluster = None

    def map(self, fn, jobs: list, progress: Progress, describe) -> list:
        """``[fn(job) for job in jobs]``, each finished job's ``describe(result)`` shown by
        ``progress``. A job's exception is raised here (the rest are cancelled); a cluster that
        loses its scheduler, or a job whose workers keep dying, is a StudyError."""
        if self.client is None:
            out = []
            for job in jobs:
                out.append(fn(job))
                progress.update(describe(out[-1]))
            return out
        from distributed import as_completed

        # As many jobs in flight as the cluster has worker threads (workers that join later
        # get work too), the next handed out as one finishes, in the jobs' order: Dask's
        # scheduler would otherwise queue two jobs on a one-thread worker (its
        # worker-saturation), so the two longest could land on one worker while another idles.
        pending, index, futures, finished = iter(enumerate(jobs)), {}, [], []
        running = as_completed()

        def top_up() -> None:
            want = max(1, self.threads()) - (len(futures) - len(finished))
            for _, (i, job) in zip(range(want), pending):
                fut = self.client.submit(fn, job, pure=False, key=f"{fn.__name__}-{i}-{secrets.token_hex(4)}")
                index[fut.key] = i
                futures.append(fut)
                running.add(fut)

        done: list = [None] * len(jobs)
        progress.tick()
        try:
            top_up()
            for fut in running:
                i = index[fut.key]
                try:
                    done[i] = fut.result()
                except Exception as exc:
                    if _from_the_cluster(exc):
                        raise StudyError(f"{self.description}: {fn.__name__} of {jobs[i]!r:.120} did not run: "
                                         f"{_reason(exc)}") from None
                    raise
                finished.append(i)
                top_up()
                progress.update(describe(done[i]))
        except BaseException:
            self.client.cancel(futures)
            raise
        finally:
            progress.close()
        return done

    def threads(self) -> int:
        """The cluster's worker threads now (its workers, one thread each)."""
        return sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values())


def _from_the_cluster(exc: BaseException) -> bool:
    """Whether ``exc`` is the cluster's failure (a worker died, the scheduler went away) rather
    than the job's own exception."""
    import asyncio
    import concurrent.futures

    return (type(exc).__module__.split(".")[0] == "distributed"
            or isinstance(exc, (asyncio.CancelledError, concurrent.futures.CancelledError)))


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}"[:300] if text else type(exc).__name__
