"""The CPU threads one test may give Taichi: the cores it may run on shared out among the
pytest-xdist workers running side by side (all of them with "-n 0").

The team kernel's threads spin while they wait for each other, so two workers that each
start as many threads as there are cores slow each other down. Tests that are
about the thread count itself (1 against 2 threads, a team of 2) ask for 2 regardless."""

import os

from taichi_shrink.runtime import cores

#: pytest-xdist workers of this test session (1 without xdist or with "-n 0")
WORKERS = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1))
#: Taichi threads of one worker
THREADS = max(1, cores() // WORKERS)
