"""What each experiment is, as data: one :class:`~experiments.tables.tabledef.TableDef` per paper table (its env,
columns, methods, curriculum schedules by kind, thresholds, budgets and the paper's numbers), the regularisers'
composite table and the loss-landscape figure. Nothing here imports JAX at module level."""
