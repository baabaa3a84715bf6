"""Commands the tests run as processes of their own, to stop them with a signal."""

import os
import signal
import subprocess
import sys
import time

#: the environment of such a command: no Taichi banner on its output
ENV = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}


def terminate_when(argv, ready, what: str, timeout: float = 120.0) -> tuple[int, str]:
    """Run ``python -m taichi_shrink *argv``, send it SIGTERM once ``ready()`` holds, and
    return its exit status and stderr. Fails if it ends first, or if ``ready`` does not
    hold within ``timeout`` s (``what``: what it waits for, for the message)."""
    proc = subprocess.Popen([sys.executable, "-m", "taichi_shrink", *map(str, argv)], env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    try:
        while not ready():
            assert proc.poll() is None, f"the command ended before it was stopped: {proc.stderr.read()}"
            assert time.monotonic() - t0 < timeout, f"{what}: not within {timeout:g} s"
            time.sleep(0.01)
        proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=60)[1]
    finally:
        proc.kill()
    return proc.returncode, err
