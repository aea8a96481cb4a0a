"""Polling helper shared by the tests that talk to threads, sockets and simulated buses."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(pred: Callable[[], object], timeout_s: float = 3.0, period_s: float = 0.005) -> bool:
    """Poll ``pred`` every ``period_s`` until it is truthy or ``timeout_s`` passed; its last truth value.

    A bound on the wait, not a speed assertion: a passing test returns as soon as ``pred`` holds.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(period_s)
    return bool(pred())
