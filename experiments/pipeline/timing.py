"""Wall-clock timing shared by the runner and the benchmarks."""

from __future__ import annotations

import time


class Timer:
    """``with Timer() as t: ...`` then ``t.seconds``: the block's wall time (``time.perf_counter``)."""

    def __enter__(self):
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.start
