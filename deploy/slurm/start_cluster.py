"""Start a Dask cluster of firesmoke render workers as Slurm jobs, print its scheduler's
address, and keep it up until Ctrl-C (docs/scale.md):

    python deploy/slurm/start_cluster.py --jobs 8 &            # on the login node
    python -m firesmoke_addon.render CASE.smv --frames 0:600:0.04 --out /shared/renders/room_####.exr \\
        --scheduler "$(cat scheduler_address.txt)" --set threads=16

The worker settings come from dask-jobqueue's configuration (deploy/slurm/jobqueue.yaml,
copied to ~/.config/dask/). Needs `pip install dask-jobqueue` on the login node. Not run in
this repository's CI: there is no Slurm there.
"""

from __future__ import annotations

import argparse
import time


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", type=int, default=4, help="Slurm jobs (one render worker each)")
    parser.add_argument(
        "--address-file", default="scheduler_address.txt", help="where to write the scheduler's address for --scheduler"
    )
    args = parser.parse_args()
    from dask_jobqueue import SLURMCluster

    cluster = SLURMCluster()  # everything from the jobqueue.slurm configuration
    cluster.scale(jobs=args.jobs)
    with open(args.address_file, "w") as fh:
        fh.write(cluster.scheduler_address + "\n")
    print(cluster.job_script())
    print(
        f"scheduler at {cluster.scheduler_address} (written to {args.address_file}); Ctrl-C stops the workers",
        flush=True,
    )
    try:
        while True:
            time.sleep(60)
    except KeyboardInterrupt:
        cluster.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
