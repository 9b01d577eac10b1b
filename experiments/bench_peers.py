"""Our trainer beside the two peer PPOs of ``../shared/peers/``, same settings, one after the other on this machine.

    python -m experiments.bench_peers [--peers-dir ../shared/peers] [--rejax-python PATH] [--seeds 1 32]
                                      [--out bench_results/bench_peers.json]

Runs, for each ``--seeds`` count: the PureJaxRL-style single file (``purejax_ppo.py``, this interpreter, one XLA
device), rejax 0.1.3 (``rejax_ppo.py`` under ``--rejax-python``: rejax needs its own venv, see the peers' README;
skipped when not given), and ``experiments.bench_ppo --config peers`` on 1 host device and, for more than one
seed, on 2. Every case is a fresh process with a timeout. The peers read the copied folder, never the shared one
in place (it is read-only). Prints a Markdown table (training env steps/s, compile excluded; compile seconds;
the ratio to each peer) and writes JSON."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path


def _result_line(stdout: str) -> dict:
    for line in reversed(stdout.splitlines()):
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    raise RuntimeError("no RESULT line in the peer's output:\n" + stdout[-2000:])


def _run(cmd: list[str], timeout: float, cwd=None, env=None) -> str:
    print("$ " + " ".join(cmd), flush=True)
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if done.returncode:
        raise RuntimeError(f"{cmd[0]} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return done.stdout


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peers-dir", default=str(Path(__file__).resolve().parents[2] / "shared" / "peers"))
    ap.add_argument("--rejax-python", default=None, help="python of a venv with rejax==0.1.3 gymnax==1.0.1")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 32])
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per case")
    ap.add_argument("--out", default="bench_results/bench_peers.json")
    args = ap.parse_args(argv)

    from experiments.benchlib import machine_info, print_table, write_json

    work = Path(tempfile.mkdtemp(prefix="peers-"))
    peers = work / "peers"
    shutil.copytree(args.peers_dir, peers)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("XLA_FLAGS", None)  # the peers run on one XLA device
    rows = []
    for seeds in args.seeds:
        common = ["--num-envs", "8", "--num-seeds", str(seeds), "--seed", "0"]
        res = _result_line(_run([sys.executable, "purejax_ppo.py", *common], args.timeout, cwd=peers, env=env))
        rows.append({"impl": "PureJaxRL-style single file", "seeds": seeds, "devices": 1, "sps": res["sps"],
                     "compile_s": res["compile_s"]})
        if args.rejax_python:
            res = _result_line(_run([args.rejax_python, "rejax_ppo.py", *common], args.timeout, cwd=peers,
                                    env=env))
            rows.append({"impl": "rejax 0.1.3", "seeds": seeds, "devices": 1, "sps": res["sps"],
                         "compile_s": res["compile_s"]})
        for devices in ([1, 2] if seeds > 1 else [1]):
            out = work / f"ours-{seeds}-{devices}.json"
            _run([sys.executable, "-m", "experiments.bench_ppo", "--config", "peers", "--runs", str(seeds),
                  "--devices", str(devices), "--out", str(out)], args.timeout)
            row = json.loads(out.read_text())["rows"][0]
            rows.append({"impl": "eieo-jax (bench_ppo --config peers)", "seeds": seeds, "devices": row["devices"],
                         "sps": row["steps_per_s"], "compile_s": row["compile_s"]})
        print(json.dumps(rows[-1]), flush=True)
    for r in rows:
        same = [p for p in rows if p["seeds"] == r["seeds"] and not p["impl"].startswith("eieo")]
        for p in same:
            key = "vs_rejax" if p["impl"].startswith("rejax") else "vs_purejax"
            r[key] = r["sps"] / p["sps"]
    table = print_table(rows, [("impl", "implementation", "s"), ("seeds", "seeds", "d"), ("devices", "devices", "d"),
                               ("sps", "env steps/s", ",.0f"), ("compile_s", "compile (s)", ".1f"),
                               ("vs_purejax", "× PureJaxRL-style", ".2f"), ("vs_rejax", "× rejax", ".2f")])
    write_json(args.out, {"benchmark": "peers", "rows": rows, "table": table, "machine": machine_info(),
                          "argv": vars(args)})
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
