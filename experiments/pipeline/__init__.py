"""How a sweep runs: :mod:`.plan` (phase 1's sources and thresholds, the grid of runs grouped by compiled program),
:mod:`.execute` (fixed batches or pools, records appended as runs finish), and what they stand on: the runner
(:mod:`.runner`, :mod:`.pool`, :mod:`.autobarrier`), the caches (:mod:`.sources`, :mod:`.store`), run identity
(:mod:`.runkey`, :mod:`.runkey_v1`), host devices and timers. The package itself imports nothing, so the CLI can set
the host devices (:mod:`.hostdevices`) before JAX starts."""
