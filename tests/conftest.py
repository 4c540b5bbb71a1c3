"""Fixtures every test file may use: a CAN_*-free environment, a free port, a python-can-remote hub.

The hub is a real ``python -m can_remote`` process bound to 127.0.0.1 (its
default is 0.0.0.0, which must never be used here) relaying a server-side
``virtual`` channel between its WebSocket clients.  It logs DEBUG to stderr;
that goes to a file in the test's tmp dir, shown when the hub fails to start.
"""
from __future__ import annotations

import os
import signal
import sys
import uuid

import pytest

sys.path.insert(0, os.path.dirname(__file__))  # so test files can `import _procs`

import _procs  # noqa: E402


def pytest_configure(config):
    """The processes a test starts get SIGINT as a terminal gives it, however the suite was started.

    A non-interactive shell starts a background job (``scripts/stress-suite ... &``) with SIGINT
    ignored; an ignored signal stays ignored across fork and exec, and a Python started so installs
    no KeyboardInterrupt handler: every process a test started would ignore its Ctrl-C (seen: the
    sweep's Ctrl-C test, SigIgn 0x1001007, the sweep flying all 50 runs to exit 0).  A handler, unlike
    an ignore, does not survive exec: with pytest's own SIGINT handled again, children start at the
    default.  (Run in each pytest-xdist worker too; off the main thread signal.signal is refused.)"""
    try:
        if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
            signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:
        pass


@pytest.fixture(autouse=True)
def _no_can_env(monkeypatch):
    """python-can merges CAN_INTERFACE/CAN_CHANNEL/CAN_CONFIG... into bus arguments: strip them."""
    for key in list(os.environ):
        if key.startswith("CAN_"):
            monkeypatch.delenv(key, raising=False)
    yield


@pytest.fixture
def free_port() -> int:
    """A TCP port on 127.0.0.1 free a moment ago."""
    return _procs.free_port()


class CanHub(str):
    """The hub's URL (a str, ``ws://127.0.0.1:PORT/``) with its port, channel and process attached."""

    port: int
    channel: str
    child: _procs.Child
    log_path: str

    @property
    def spec(self) -> str:
        """The bus spec a client passes: ``can:remote:ws://127.0.0.1:PORT/``."""
        return f"can:remote:{self}"


def start_can_hub(log_dir, port: int | None = None, channel: str | None = None, timeout: float = 20.0) -> CanHub:
    """Start a python-can-remote hub process on 127.0.0.1 and wait until it accepts connections."""
    port = port or _procs.free_port()
    channel = channel or f"hub-{uuid.uuid4().hex[:8]}"
    log_path = os.path.join(str(log_dir), f"can_hub_{port}.log")
    child = _procs.spawn_module("can_remote", "-i", "virtual", "-c", channel, "-H", "127.0.0.1",
                                "-p", str(port), stderr_path=log_path)
    try:
        _procs.wait_for_port(port, timeout=timeout, child=child)
    except AssertionError as exc:
        child.terminate()
        with open(log_path, errors="replace") as f:
            tail = f.read()[-2000:]
        raise AssertionError(f"{exc}; hub log: {tail}") from None
    hub = CanHub(f"ws://127.0.0.1:{port}/")
    hub.port, hub.channel, hub.child, hub.log_path = port, channel, child, log_path
    return hub


@pytest.fixture
def can_hub(tmp_path):
    """A python-can-remote hub on 127.0.0.1: yields its URL ``ws://127.0.0.1:PORT/`` (see CanHub)."""
    hub = start_can_hub(tmp_path)
    try:
        yield hub
    finally:
        hub.child.terminate()


@pytest.fixture(params=("python", "c"), ids=("core-python", "core-c"))
def firmware_core(request, monkeypatch) -> str:
    """The firmware core this test runs the virtual rig on: every RigFirmware built in this process,
    and (through ``tests._cores.core_line``) the rig files of heli-rig processes the test starts.
    Without a C compiler the C case skips with the reason (in CI, ``CI=true``, it fails instead)."""
    import _cores
    from firmware_sim.firmware import RigFirmware
    if request.param == "c":
        why = _cores.c_core_unavailable()
        if why is not None:
            if _cores.in_ci():
                pytest.fail(f"the C firmware core must build in CI: {why}")
            pytest.skip(f"C firmware core: {why}")
    monkeypatch.setattr(RigFirmware, "default_core", request.param)
    return request.param


#: The test files whose flights keep the wall clock (a host and a rig process on a pty, a CAN hub or
#: SocketCAN; a browser on a live flight; the stress script's own runs with a CPU hog).  Under
#: pytest-xdist (``-n auto --dist loadgroup``, the project's default) they are one group, run one after
#: another on one worker, so that at most one wall-clock flight runs at a time while the other workers
#: fly lockstep (simulated time, which no load can make late).  Their bounds hold under load anyway (the
#: stress runs with a CPU hog prove it); this keeps them from loading each other on a 2-core machine.
WALL_CLOCK_FILES = frozenset({
    "test_cpu_latency", "test_fault_suite", "test_firmware_rules", "test_log_dir_one_run", "test_one_sender", "test_pil",
    "test_plant_link", "test_rig_process", "test_runtime_realtime", "test_runtime_safety",
    "test_sample_trigger", "test_scope", "test_sd_notify", "test_socketcan", "test_stress_suite", "test_timing_fault",
    "test_transports",
})


def pytest_collection_modifyitems(config, items):
    """Every test in an xdist group: the wall-clock files' one, or its file's own (a file's tests then
    share one worker and its module-scoped fixtures, flown once: identify's flights, the sweeps)."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        stem = item.path.stem
        item.add_marker(pytest.mark.xdist_group("wall-clock" if stem in WALL_CLOCK_FILES else stem))
