"""One process of the two-process loopback test (tests/experiments/test_distributed.py): join, run a tiny group
with the run axis over both processes' devices, and (process 0) write the records as JSON."""

import json
import sys

from experiments.pipeline.hostdevices import init_distributed, use_host_devices

if __name__ == "__main__":
    address, index, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    use_host_devices(1)
    init_distributed(f"{address},2,{index}")
    import jax

    from tests.experiments.test_distributed import make_group
    from experiments.pipeline.runner import run_group

    assert jax.device_count() == 2 and jax.local_device_count() == 1
    records = run_group(make_group(), chunk_updates=1, log=lambda s: None, record_trajectories=False).records
    if index == 0:
        with open(out, "w") as fh:
            json.dump(records, fh)
