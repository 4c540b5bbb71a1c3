"""Where a sweep's runs execute: a Dask ``distributed`` client, never a pool of our own.

* ``--workers N`` (default: one per core): a ``LocalCluster`` of N worker processes, one thread
  each (a lockstep flight is pure Python: threads would share one GIL), on 127.0.0.1 only;
* ``--scheduler tcp://HOST:PORT``: an existing scheduler and whatever workers it has;
* ``--workers 0``: no cluster, each run in this process, one after another (the sequential
  reference, and a way to debug one run).

A worker that dies mid-run loses nothing: the scheduler gives its tasks to another worker
(``distributed.scheduler.allowed-failures`` times, 3 by default); a task that killed that many
workers is a failed result (``KilledWorker``), as is any other error.  Ctrl-C cancels what has not
finished and returns what has.
"""
from __future__ import annotations

import logging
import os
import signal
import sys
import time
import uuid

from ..schema import ConfigError
from .tasks import fingerprint, fly, warm

#: how long a --scheduler address may take to answer
SCHEDULER_TIMEOUT_S = 5.0
#: how long a scheduler may be without workers before the sweep gives up
WORKER_WAIT_S = 60.0


def _quiet_dask() -> None:
    """Dask reports a lost worker or a retried connection on stderr: the sweep says what matters itself."""
    for name in ("distributed", "tornado"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def _failed(task: dict, why: str) -> dict:
    return {"result": {"id": task["id"], "exit_code": None, "status": "failed", "failed": [why],
                       "inside_limits": False, "reached": None, "held": {}, "faults": [], "exit_reason": "error",
                       "tracking": {}, "voltages": {}, "steps": {}, "stderr": [], "summary": {}},
            "execution": {"worker": None, "run_s": None}}


class Progress:
    """A bar on a terminal (tqdm); otherwise one line per finished run on stdout (a batch job's log)."""

    def __init__(self, total: int, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.bar = None
        self.total = total
        self.done = self.failed = 0
        if self.stream.isatty():
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="run", file=self.stream, dynamic_ncols=True)

    def __call__(self, out: dict) -> None:
        res = out["result"]
        self.done += 1
        if res["status"] != "passed":
            self.failed += 1
        if self.bar is not None:
            self.bar.set_postfix_str(f"{self.failed} failed")
            self.bar.update(1)
        else:
            why = "; ".join(res["failed"])
            print(f"[{self.done}/{self.total}] {res['id']}: {res['status']}" + (f" ({why})" if why else ""),
                  flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def connect(workers: int | None, scheduler: str | None):
    """(client, cluster or None, description); ConfigError when it cannot be had."""
    _quiet_dask()
    from distributed import Client, LocalCluster

    if scheduler is not None:
        if not scheduler.startswith(("tcp://", "tls://", "ws://", "wss://", "inproc://", "ucx://")):
            raise ConfigError(f"--scheduler: {scheduler!r} is not a scheduler address (tcp://HOST:PORT)")
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"--scheduler: {scheduler} did not answer within {SCHEDULER_TIMEOUT_S:g} s "
                              f"({type(exc).__name__})") from None
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except (TimeoutError, OSError):
            client.close()
            raise ConfigError(f"--scheduler: {scheduler} has had no worker for {WORKER_WAIT_S:g} s") from None
        return client, None, f"scheduler {scheduler}"
    n = workers if workers is not None else (os.cpu_count() or 1)
    # The worker processes start with SIGINT ignored (an ignored signal stays ignored across exec): a
    # Ctrl-C on the terminal reaches the whole process group, and it is this process that decides
    # (cancel, write what finished, close the cluster), not each worker with a traceback of its own.
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.CRITICAL, scheduler_port=0)
    finally:
        signal.signal(signal.SIGINT, old)
    client = Client(cluster, set_as_default=False)
    return client, cluster, f"LocalCluster of {n} worker process{'es' if n != 1 else ''}"


def check_workers(client, remote: bool) -> dict:
    """Import everything on every worker (so the first flight is not timed with the imports) and compare
    the code each runs with this checkout's.  Workers on another machine running other code: ConfigError."""
    prints = client.run(warm)
    mine = fingerprint()
    other = {w: f for w, f in prints.items() if f != mine}
    if other and remote:
        w, f = next(iter(other.items()))
        raise ConfigError(f"--scheduler: worker {w} runs other heli-hil code than this checkout "
                          f"(fingerprint {f}, here {mine}): the runs would not be this code's")
    return prints


class Session:
    """A connected Dask client (and the LocalCluster it owns), or none at all (``--workers 0``)."""

    def __init__(self, client=None, cluster=None, where: str = "", info: dict | None = None) -> None:
        self.client, self.cluster, self.where = client, cluster, where
        self.info = info or {}

    def close(self) -> None:
        for closer in (self.client, self.cluster):
            if closer is not None:
                try:
                    closer.close()
                except Exception:  # noqa: BLE001 - closing on the way out: best effort
                    pass
        self.client = self.cluster = None


def open_session(workers: int | None, scheduler: str | None) -> Session:
    """Connect (and warm and check every worker); ConfigError when no usable cluster can be had."""
    t0 = time.monotonic()
    if workers == 0 and scheduler is None:
        warm()
        return Session(where="this process, one run after another (--workers 0)",
                       info={"workers": 0, "start_s": time.monotonic() - t0})
    client, cluster, where = connect(workers, scheduler)
    session = Session(client, cluster, where)
    try:
        prints = check_workers(client, remote=scheduler is not None)
    except BaseException:
        session.close()
        raise
    session.info = {"workers": len(prints), "worker_fingerprints": prints, "start_s": time.monotonic() - t0}
    return session


def execute(session: Session, tasks: list[dict], progress=None) -> tuple[dict[str, dict], dict]:
    """Run every task; ({task id: {"result", "execution"}}, execution info).  Ctrl-C: what finished,
    and ``info["interrupted"]``."""
    outs: dict[str, dict] = {}
    info: dict = {"where": session.where, "interrupted": False, "fingerprint": fingerprint(), **session.info}
    tick = progress or (lambda out: None)
    t0 = time.monotonic()
    if session.client is None:
        try:
            for t in tasks:
                out = fly(t)
                if str(out["result"].get("exit_reason", "")).startswith("stopped by"):
                    # Ctrl-C (or SIGTERM) reached the run's own handler in this process: the sweep stops,
                    # and the run it cut short is not a result
                    info["interrupted"] = True
                    break
                outs[t["id"]] = out
                tick(out)
        except KeyboardInterrupt:
            info["interrupted"] = True
        info["tasks_wall_s"] = time.monotonic() - t0
        return outs, info

    from distributed import as_completed
    client = session.client
    futures = []
    try:
        tag = uuid.uuid4().hex[:8]
        by_key = {}
        for i, t in enumerate(tasks):
            fut = client.submit(fly, t, key=f"heli-run-{tag}-{i:06d}", pure=False)
            by_key[fut.key] = t
            futures.append(fut)
        for fut in as_completed(futures, loop=client.loop):
            t = by_key[fut.key]
            try:
                out = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker, a lost connection: a failed run
                out = _failed(t, f"worker error: {type(exc).__name__}: {exc}")
            fut.release()
            outs[t["id"]] = out
            tick(out)
    except KeyboardInterrupt:
        info["interrupted"] = True
        try:
            client.cancel([f for f in futures if not f.done()], force=True)
        except BaseException:  # noqa: BLE001 - cancelling on the way out: best effort
            pass
    info["tasks_wall_s"] = time.monotonic() - t0
    return outs, info
