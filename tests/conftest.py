"""Shared test setup: the ``vcan`` marker and the ``vcan0`` / ``vcan1`` channel fixtures.

A test marked ``vcan`` (every test under ``tests/vcan/`` is marked automatically) needs real SocketCAN.
It is skipped when ``vcan0`` does not exist, unless ``HIL_REQUIRE_VCAN=1`` (set by ``scripts/test`` for
its vcan stage): then a missing interface is a test error and any skip of a vcan test is a failure, so
that a run which was meant to exercise SocketCAN cannot pass without doing so.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hil_gateway.rt import prepare_process

# the tests run demos and simulations in this process: set up as every command is (one BLAS thread, a heap
# that keeps its memory)
prepare_process()

_VCAN_DIR = Path(__file__).resolve().parent / "vcan"


def _require_vcan() -> bool:
    return os.environ.get("HIL_REQUIRE_VCAN", "") == "1"


def _interface_exists(name: str) -> bool:
    return Path("/sys/class/net", name).exists()


def _need_interface(name: str) -> None:
    if _interface_exists(name):
        return
    message = (
        f"SocketCAN interface {name} does not exist (run the test through scripts/test or scripts/uml-run)"
    )
    if _require_vcan():
        pytest.fail(f"{message}; HIL_REQUIRE_VCAN=1 makes this an error", pytrace=False)
    pytest.skip(message)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if _VCAN_DIR in Path(item.path).resolve().parents:
            item.add_marker(pytest.mark.vcan)


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is not None:
        _need_interface("vcan0")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]):
    outcome = yield
    report = outcome.get_result()
    if report.skipped and _require_vcan() and item.get_closest_marker("vcan") is not None:
        if not hasattr(report, "wasxfail"):
            reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
            report.outcome = "failed"
            report.longrepr = (
                f"vcan test skipped while HIL_REQUIRE_VCAN=1 (a skip is a failure here): {reason}"
            )


@pytest.fixture
def vcan0() -> str:
    """Name of the first SocketCAN test channel."""
    _need_interface("vcan0")
    return "vcan0"


@pytest.fixture
def vcan1() -> str:
    """Name of the second SocketCAN test channel (two-bus tests)."""
    _need_interface("vcan1")
    return "vcan1"
