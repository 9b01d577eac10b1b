"""Our trainer beside the two peer PPOs of ``../shared/peers/``, same settings, interleaved on this machine.

    python -m experiments.bench.peers [--peers-dir ../shared/peers] [--rejax-python PATH] [--seeds 1 32]
                                      [--repeats 1] [--steps 262144] [--baseline DIR]
                                      [--out bench_results/bench_peers.json]

Runs, for each ``--seeds`` count: the PureJaxRL-style single file (``purejax_ppo.py``, this interpreter, one XLA
device), rejax 0.1.3 (``rejax_ppo.py`` under ``--rejax-python``: rejax needs its own venv, see the peers' README;
skipped when not given), and ``experiments.bench.ppo --config peers`` on 1 host device and, for more than one
seed, on 2. ``--baseline DIR``: also run ``bench_ppo`` from another checkout of eieo-jax (e.g. a ``git worktree`` of
an older commit), labelled with its commit, for a before/after in the same run. Every case is a fresh process with
a timeout; ``--repeats`` rounds run every case once per round, in the same order, so slow phases of a noisy
machine hit every implementation alike; the table gives the median over rounds (and the range). The peers read a
copied folder, never the shared one in place (it is read-only). Prints a Markdown table (training env steps/s,
compile excluded; compile seconds; the ratio to each peer), then, for each throughput target of issue 12
(:data:`TARGETS`), the GFLOP/s our loop would need beside what a loop of only its minibatch step's matmuls reaches
in the same round (:func:`ceiling_rows`), and writes JSON."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

OURS = "eieo-jax (bench_ppo --config peers)"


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


def _commit(path: Path) -> str:
    done = subprocess.run(["git", "-C", str(path), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() or "?"


def _cases(args, peers: Path, work: Path, env: dict) -> list[tuple[dict, callable]]:
    """(row labels, run() -> {"sps", "compile_s"}) for every case of one round."""
    here = Path(__file__).resolve().parents[2]
    ours = [(OURS + f" @ {_commit(here)}", here)]
    if args.baseline:
        base = Path(args.baseline).resolve()
        ours.append((f"eieo-jax baseline @ {_commit(base)}", base))
    cases = []
    for seeds in args.seeds:
        common = ["--num-envs", "8", "--num-seeds", str(seeds), "--seed", "0", "--steps", str(args.steps)]

        def peer(python, script, common=common):
            res = _result_line(_run([python, script, *common], args.timeout, cwd=peers, env=env))
            return {"sps": res["sps"], "compile_s": res["compile_s"]}

        cases.append(({"impl": "PureJaxRL-style single file", "seeds": seeds, "devices": 1},
                      lambda peer=peer: peer(sys.executable, "purejax_ppo.py")))
        if args.rejax_python:
            cases.append(({"impl": "rejax 0.1.3", "seeds": seeds, "devices": 1},
                          lambda peer=peer: peer(args.rejax_python, "rejax_ppo.py")))
        for (label, root), every in ((o, e) for o in ours for e in args.ours_eval_every):
            for devices in ([1, 2] if seeds > 1 else [1]):
                def mine(root=root, seeds=seeds, devices=devices, every=every):
                    out = work / f"ours-{seeds}-{devices}-{every}.json"
                    _run([sys.executable, "-m", "experiments.bench.ppo", "--config", "peers", "--runs", str(seeds),
                          "--devices", str(devices), "--steps", str(args.steps), "--out", str(out)]
                         + ([] if every == "16" else ["--eval-every", every]), args.timeout,
                         cwd=root, env={**os.environ, "PYTHONPATH": str(root)})
                    got = json.loads(out.read_text())
                    row = got["rows"][0]
                    return {"sps": row["steps_per_s"], "compile_s": row["compile_s"],
                            "flops_per_env_step": got["flops_per_env_step"], "shaped_gflops": row["shaped_gflops"]}

                tag = "" if every == "16" else f" (eval every {every})"
                cases.append(({"impl": label + tag, "seeds": seeds, "devices": devices}, mine))
    return cases


#: the issue's throughput targets: (peer, factor, seeds (None: any count but 1), devices of our row)
TARGETS = [("rejax 0.1.3", 1.0, 1, 1), ("rejax 0.1.3", 1.5, None, 2), ("PureJaxRL-style single file", 2.0, None, 2)]


def ceiling_rows(rows: list[dict]) -> list[dict]:
    """For each target ("≥ f × a peer's env steps/s"), the GFLOP/s our loop must then run at (our model FLOPs per
    env step × f × the peer's median), beside what ours runs at and what a scan of only the minibatch step's dense
    matmuls reaches for the same runs on the same devices. A target above that matmul-only loop cannot be met by
    a loop that also does everything else a PPO step does (Adam, the clip, tanh, the loss, the env)."""
    out = []
    for peer_name, factor, seeds, devices in TARGETS:
        for peer in (r for r in rows if r["impl"] == peer_name and (r["seeds"] == seeds or
                                                                    (seeds is None and r["seeds"] > 1))):
            ours = [r for r in rows if r["impl"].startswith(OURS) and r["seeds"] == peer["seeds"]
                    and r["devices"] == devices and "(eval every" not in r["impl"]]
            if not ours:
                continue
            samples = ours[0]["samples"]
            flops = samples[0]["flops_per_env_step"]
            shaped = statistics.median(s["shaped_gflops"] for s in samples)
            needed = factor * peer["sps"]
            out.append({"target": f"≥ {factor:g}× {peer_name}", "seeds": peer["seeds"], "devices": devices,
                        "needed_sps": needed, "needed_gflops": needed * flops / 1e9,
                        "ours_gflops": ours[0]["sps"] * flops / 1e9, "shaped_gflops": shaped,
                        "needed_of_shaped": needed * flops / 1e9 / shaped})
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peers-dir", default=str(Path(__file__).resolve().parents[3] / "shared" / "peers"))
    ap.add_argument("--rejax-python", default=None, help="python of a venv with rejax==0.1.3 gymnax==1.0.1")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 32])
    ap.add_argument("--steps", type=int, default=262_144, help="env steps per seed (the peers' README: 262,144)")
    ap.add_argument("--repeats", type=int, default=1, help="rounds of every case (median reported)")
    ap.add_argument("--baseline", default=None, metavar="DIR", help="another eieo-jax checkout to run beside")
    ap.add_argument("--ours-eval-every", nargs="+", default=["16"], metavar="N|end",
                    help="our evaluation period(s), one case each (bench_ppo --eval-every; 16 = the peers config's, "
                         "'end' = once after the last update, as rejax's script evaluates)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per case")
    ap.add_argument("--out", default="bench_results/bench_peers.json")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")

    from experiments.bench.lib import machine_info, print_table, write_json

    work = Path(tempfile.mkdtemp(prefix="peers-"))
    peers = work / "peers"
    shutil.copytree(args.peers_dir, peers)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("XLA_FLAGS", None)  # the peers run on one XLA device
    cases = _cases(args, peers, work, env)
    samples = [[] for _ in cases]
    for round_ in range(args.repeats):
        for (labels, run), got in zip(cases, samples):
            got.append(run())
            print(f"round {round_ + 1}/{args.repeats}: {json.dumps({**labels, **got[-1]})}", flush=True)
    rows = []
    for (labels, _), got in zip(cases, samples):
        sps = [g["sps"] for g in got]
        rows.append({**labels, "sps": statistics.median(sps), "sps_min": min(sps), "sps_max": max(sps),
                     "compile_s": statistics.median(g["compile_s"] for g in got), "samples": got})
    for r in rows:
        for p in (p for p in rows if p["seeds"] == r["seeds"] and not p["impl"].startswith("eieo")):
            key = "vs_rejax" if p["impl"].startswith("rejax") else "vs_purejax"
            r[key] = r["sps"] / p["sps"]
            r[key.replace("vs_", "compile_vs_")] = r["compile_s"] / p["compile_s"]
    table = print_table(rows, [("impl", "implementation", "s"), ("seeds", "seeds", "d"), ("devices", "devices", "d"),
                               ("sps", "env steps/s (median)", ",.0f"), ("sps_min", "min", ",.0f"),
                               ("sps_max", "max", ",.0f"), ("compile_s", "compile (s)", ".1f"),
                               ("vs_purejax", "× PureJaxRL-style", ".2f"), ("vs_rejax", "× rejax", ".2f"),
                               ("compile_vs_rejax", "compile × rejax", ".2f")])
    ceiling = ceiling_rows(rows)
    if ceiling:
        print("\nWhat each target asks of our loop, against a loop of nothing but its minibatch step's matmuls at "
              "the same shapes, runs and devices (bench_ppo's probe, measured right after the row; medians):")
        ceiling_table = print_table(ceiling, [
            ("target", "target", "s"), ("seeds", "seeds", "d"), ("devices", "devices", "d"),
            ("needed_sps", "env steps/s needed", ",.0f"), ("needed_gflops", "GFLOP/s needed", ".1f"),
            ("ours_gflops", "ours (GFLOP/s)", ".1f"), ("shaped_gflops", "matmul-only loop (GFLOP/s)", ".1f"),
            ("needed_of_shaped", "needed / matmul-only", ".0%")])
    else:
        ceiling_table = None
    write_json(args.out, {"benchmark": "peers", "rows": rows, "table": table, "ceiling": ceiling,
                          "ceiling_table": ceiling_table, "machine": machine_info(), "argv": vars(args)})
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
