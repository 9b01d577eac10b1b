"""Benchmarks: each prints a table and writes JSON (``python -m experiments.bench.<name>``; :mod:`.lib` holds the
shared timing, watchdog and machine helpers)."""
