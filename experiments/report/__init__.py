"""What a sweep's records become: scores and tables (:mod:`.scoring`), the sweep's table files (:mod:`.summary`),
figures (:mod:`.plots`), and the committed snapshots' tools (:mod:`.snapshot`, :mod:`.index`, :mod:`.check`,
:mod:`.bench_index`)."""
