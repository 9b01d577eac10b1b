"""Sweeps, benchmarks, tables and plots built on :mod:`eieo_jax` and :mod:`envs`."""
