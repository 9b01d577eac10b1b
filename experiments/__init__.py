"""Sweeps, benchmarks, tables and plots built on :mod:`eieo_jax` and :mod:`envs`, by role:

* :mod:`experiments.sweep` — the command line (``python -m experiments.sweep TABLE ...``);
* :mod:`experiments.tables` — what each experiment is (a ``TableDef`` per paper table);
* :mod:`experiments.pipeline` — plan → execute (sources, thresholds, programs, pools, caches, run keys);
* :mod:`experiments.report` — scores, tables, figures and the committed snapshots' tools;
* :mod:`experiments.bench` — benchmarks (a table printed, JSON written);
* :mod:`experiments.probes` — one-off measurements behind committed results;
* ``experiments/results/`` — the committed snapshots (data), ``experiments/notebooks/`` — the quickstart.
"""
