"""Speed-up of a campaign on 2 dask worker processes over the same runs one after another.

    python benchmarks/campaign_speedup.py [--robots 100] [--stop-time 20] [--json]

The sweep: the paper's ring, kp x kij x robots.seed = 3 x 2 x 2 = 12 runs. "Serial" runs the
campaign's own task (simulate, write result.csv and summary.json) twelve times in this
process; "dask" runs the same sweep through ``regionform.campaign.sweep.run`` on a LocalCluster of
2 processes with one thread each. The cluster's start-up is timed on its own and included in
the end-to-end speed-up. Timings are wall seconds on whatever else the machine is doing.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

SWEEP = """
base = "{ring}"
[fixed]
"robots.count" = {robots}
"simulation.stop_time" = {stop}
"simulation.step" = 2e-3
[grid]
"controller.kp" = [5.0, 10.0, 20.0]
"controller.kij" = [25.0, 50.0]
"robots.seed" = [1, 2]
"""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=100)
    p.add_argument("--stop-time", type=float, default=20.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    args = p.parse_args(argv)

    from distributed import Client, LocalCluster

    from regionform.campaign import sweep as campaign

    with tempfile.TemporaryDirectory(prefix="campaign_speedup_") as tmp:
        tmp = Path(tmp)
        sweep_file = tmp / "sweep.toml"
        sweep_file.write_text(SWEEP.format(ring=REPO / "scenarios" / "ring.toml", robots=args.robots,
                                           stop=args.stop_time))
        sweep = campaign.load_sweep(sweep_file)

        serial_out = tmp / "serial"
        (serial_out / "runs").mkdir(parents=True)
        started = time.perf_counter()
        for spec in sweep.runs:
            row = campaign.execute_run({"run_id": spec.run_id("engine"), "raw": spec.raw, "source": sweep.base,
                                        "base_dir": sweep.base_dir, "out": str(serial_out), "backend": "engine",
                                        "fmu_dir": str(serial_out / "fmu")})
            assert row["status"] == "complete", row
        serial = time.perf_counter() - started

        started = time.perf_counter()
        with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                          silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            client.wait_for_workers(args.workers)
            startup = time.perf_counter() - started
            started = time.perf_counter()
            frame = campaign.run(sweep, client=client, out=tmp / "dask", figures=False)
            distributed_runs = time.perf_counter() - started
        assert len(frame) == len(sweep.runs) and set(frame["status"]) == {"complete"}

    report = {
        "runs": len(sweep.runs), "robots": args.robots, "stop_time": args.stop_time, "workers": args.workers,
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "serial_s": round(serial, 3), "dask_runs_s": round(distributed_runs, 3),
        "cluster_startup_s": round(startup, 3),
        "speedup_runs": round(serial / distributed_runs, 3),
        "speedup_end_to_end": round(serial / (distributed_runs + startup), 3),
        # other processes compete for the cores: with a load above the core count no speed-up is possible
        "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
    }
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{report['runs']} runs of the ring ({args.robots} robots, {args.stop_time:g} s simulated) on "
              f"{report['cores']} cores")
        print(f"  one after another      {serial:7.2f} s")
        print(f"  dask, {args.workers} processes     {distributed_runs:7.2f} s  (+ {startup:.2f} s to start the cluster)")
        print(f"  speed-up               {report['speedup_runs']:.2f}x  "
              f"({report['speedup_end_to_end']:.2f}x with the start-up)")
        print(f"  load average {report['load_average_1min']} (other processes share the cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
