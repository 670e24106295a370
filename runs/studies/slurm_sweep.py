"""Run a study on a Slurm cluster with dask-jobqueue (an example launch script; edit it for your site).

dask-jobqueue is not a dependency of fipy_rafts: install it next to the package on the cluster's login node
(``pip install dask-jobqueue``). This script submits Slurm jobs, each running one dask worker process with one
thread (every run is single-threaded), waits for the workers, runs the sweep on them and releases the jobs:

    python runs/studies/slurm_sweep.py runs/paper/fig3B-activation-vs-E.toml --jobs 12 \\
        --queue normal --walltime 02:00:00 --output results/paper-fig3B

Equivalent by hand, with a scheduler that outlives the sweep (e.g. to resume it later from another shell):

    # in Python on the login node, keep this process alive:
    #   from dask_jobqueue import SLURMCluster
    #   cluster = SLURMCluster(cores=1, processes=1, memory="4GB", walltime="02:00:00",
    #                          job_script_prologue=["export OMP_NUM_THREADS=1 MPLBACKEND=Agg"])
    #   cluster.scale(jobs=12); print(cluster.scheduler_address)
    # then, from any shell that reaches the scheduler:
    #   fipy-rafts sweep runs/paper/fig3B-activation-vs-E.toml --scheduler tcp://HOST:PORT

The run folders must be on a file system that the compute nodes and the login node share.
"""
import argparse
import logging

from fipy_rafts.study import load_study
from fipy_rafts.sweep import WORKER_ENVIRONMENT, run_study


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study")
    p.add_argument("--jobs", type=int, default=8, help="Slurm jobs, one single-threaded worker each")
    p.add_argument("--queue", default=None, help="Slurm partition")
    p.add_argument("--account", default=None)
    p.add_argument("--memory", default="4GB", help="memory per job")
    p.add_argument("--walltime", default="02:00:00", help="time limit per job (longer than the longest run)")
    p.add_argument("--output", default=None)
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")

    from dask_jobqueue import SLURMCluster  # only on the cluster

    study = load_study(args.study)  # validate every run before asking Slurm for anything
    exports = " ".join(f"{k}={v}" for k, v in WORKER_ENVIRONMENT.items())
    cluster = SLURMCluster(cores=1, processes=1, memory=args.memory, walltime=args.walltime, queue=args.queue,
                           account=args.account, job_script_prologue=[f"export {exports}"])
    with cluster:
        cluster.scale(jobs=args.jobs)
        result = run_study(study, args.output, scheduler=cluster.scheduler_address)
    print(f"{result.count('completed')}/{len(result.records)} completed; summary in {result.summary_path}")


if __name__ == "__main__":
    main()
