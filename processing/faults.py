"""Fault injection for tests of interruption and resume: ``ARCPRO_FAULT=ACTION-after:N``.

A test hook, not a user option. When the variable is set, the run manifest triggers the fault
right after it has durably recorded its N-th building in this process (N >= 1), so a test
interrupts a real run at an exact point instead of racing it with a timer:

* ``kill-after:N``: the process sends itself SIGKILL (what ``kill -9`` or a power cut does);
* ``sigint-after:N``: the process sends itself SIGINT (what Ctrl-C does);
* ``raise-after:N``: :class:`FaultInjected` is raised (an unexpected crash of the driver);
* ``wait-after:N``: the process waits for a signal (at most :data:`WAIT_LIMIT_S`, then
  :class:`FaultInjected`), so that a program driving ``arcpro`` (the QGIS plugin's cancel) is
  sure to interrupt the run in the middle, whatever the speed of the machine.

An unparsable value is a configuration error (:class:`FaultSpecError`), never ignored.
"""
from __future__ import annotations

import os
import re
import signal
import time
from dataclasses import dataclass

FAULT_ENV = "ARCPRO_FAULT"
ACTIONS = ("kill", "sigint", "raise", "wait")
WAIT_LIMIT_S = 300.0
_SPEC = re.compile(r"^(?P<action>[a-z]+)-after:(?P<n>[0-9]+)$")


class FaultSpecError(ValueError):
    """``ARCPRO_FAULT`` is set to something that is not ``ACTION-after:N``."""


class FaultInjected(RuntimeError):
    """The crash asked for by ``ARCPRO_FAULT=raise-after:N``."""


@dataclass(frozen=True)
class Fault:
    action: str
    after: int  # trigger after this many buildings recorded by this process

    def trigger(self) -> None:
        if self.action == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        elif self.action == "sigint":
            os.kill(os.getpid(), signal.SIGINT)  # KeyboardInterrupt in the main thread, as Ctrl-C
        elif self.action == "wait":  # a signal's handler raises (KeyboardInterrupt, Terminated) out of the sleep
            deadline = time.monotonic() + WAIT_LIMIT_S
            while time.monotonic() < deadline:
                time.sleep(0.1)
            raise FaultInjected(f"{FAULT_ENV}=wait-after:{self.after}: no signal came within {WAIT_LIMIT_S:.0f} s")
        else:
            raise FaultInjected(f"{FAULT_ENV}={self.action}-after:{self.after}: injected crash after "
                                f"{self.after} recorded buildings")


def parse_fault(spec: str) -> Fault:
    m = _SPEC.match(spec.strip())
    if not m or m["action"] not in ACTIONS or int(m["n"]) < 1:
        raise FaultSpecError(f"{FAULT_ENV}={spec!r}: expected ACTION-after:N with ACTION one of "
                             f"{', '.join(ACTIONS)} and N >= 1 (a test hook, e.g. kill-after:3)")
    return Fault(m["action"], int(m["n"]))


def fault_from_env(environ=None) -> Fault | None:
    """The fault asked for by ``$ARCPRO_FAULT``, or None when it is unset or empty."""
    spec = (os.environ if environ is None else environ).get(FAULT_ENV, "")
    return parse_fault(spec) if spec.strip() else None
