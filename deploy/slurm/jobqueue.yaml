# dask-jobqueue configuration for rendering firesmoke sequences on a Slurm cluster
# (docs/scale.md). Copy it to ~/.config/dask/jobqueue.yaml (or point DASK_CONFIG at this
# folder) and edit the lines marked EDIT; deploy/slurm/start_cluster.py then starts the
# workers as Slurm jobs. Written for dask-jobqueue 0.9; not run in this repository's CI (no
# Slurm there).
#
# One Dask worker process per Slurm job, running one frame at a time (one Dask thread):
# the native core renders each frame with its own threads, so the job books the node's
# cores for them (job-cpu) and the render command passes `--set threads=N` with the same N.
jobqueue:
  slurm:
    name: firesmoke-worker
    cores: 1                    # Dask threads per job: one frame at a time
    processes: 1                # Dask worker processes per job
    job-cpu: 16                 # EDIT: CPUs booked per job, for the core's render threads (--set threads=16)
    memory: "16 GiB"            # EDIT: per job; room_fire (80x40x20) needs about 1 GiB a frame
    walltime: "04:00:00"        # EDIT: a job may end mid-frame; the frame's task then runs on another
    queue: null                 # EDIT: the partition (#SBATCH -p)
    account: null               # EDIT: the account (#SBATCH -A)
    interface: null             # EDIT: e.g. ib0 when the nodes reach the scheduler over InfiniBand
    death-timeout: 120          # seconds a worker waits for the scheduler before it exits
    local-directory: "$TMPDIR"  # Dask's spill folder: node-local storage
    # The Python of a venv made by `make test` (Python 3.11, the bpy wheel, numpy, the native
    # core, dask[distributed]) on storage every node sees, and the repository on its path:
    python: /shared/firesmoke/.venv/bin/python   # EDIT
    job-script-prologue:
      - export PYTHONPATH=/shared/firesmoke:$PYTHONPATH   # EDIT: the repository (firesmoke_addon)
      - export OMP_NUM_THREADS=1
    job-extra-directives: []    # e.g. ["--exclusive"] or ["--constraint=avx2"] (one CPU kind: see below)
    worker-extra-args: []
    log-directory: null
# Bit-identical frames across nodes need one CPU kind: numpy's vector kernels (the frame's
# fire model) may round differently on CPUs with other instruction sets, so constrain the
# jobs to one node type if the sequence must be byte-for-byte reproducible.
