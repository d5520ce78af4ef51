"""Suite-wide set-up.

Several tests stop a child (``merbench run``, ``bus serve``) with SIGINT, as a user's
Ctrl-C would. A suite started in the background of a non-interactive shell (``cmd &``,
``nohup``) inherits SIGINT as *ignored*, every child with it, and a Python child whose
SIGINT is ignored at start never raises KeyboardInterrupt: those tests would hang until
their time-outs. Installing Python's own handler here puts SIGINT back to the default
in every child (exec resets handled signals, but keeps ignored ones).
"""

import signal

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


# -- tests that need the machine to themselves, under pytest-xdist ----------------------
# The suite runs a file per worker (README: -n auto --dist loadfile). A test marked
# ``alone`` compares wall-clock runs with each other, which another worker's load would
# skew: it takes an exclusive lock that every other test holds shared, so it waits for
# the test running beside it to end and the other workers wait for it. A turnstile lock
# taken first keeps a waiting ``alone`` test from being starved by back-to-back tests.
import fcntl  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402

import pytest  # noqa: E402


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "alone(reason): runs with no other test beside it under pytest-xdist")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    uid = getattr(item.config, "workerinput", {}).get("testrunuid")
    if uid is None:                       # not under xdist: one test at a time anyway
        yield
        return
    base = os.path.join(tempfile.gettempdir(), f"merbench-pytest-{uid}")
    alone = item.get_closest_marker("alone") is not None
    with open(base + ".gate", "a") as gate, open(base + ".lock", "a") as lock:
        fcntl.flock(gate, fcntl.LOCK_EX)
        fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        if not alone:
            fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
            if alone:
                fcntl.flock(gate, fcntl.LOCK_UN)
