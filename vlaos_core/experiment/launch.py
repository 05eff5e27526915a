"""A sweep on a cluster: each spec one SLURM job through submitit, the records in the same results store.

    launcher = Launcher(kind="slurm", partition="gpu", gpus_per_job=1, time_min=120)
    records, table = run_specs(specs, "full", root="runs", launcher=launcher)

`run_experiment` submits the specs without a record, waits, and writes each record as its job finishes (only
the submitting process writes records, so a job that dies leaves none). Failed jobs are listed with their log
files; rerunning the same command resubmits exactly those. kind="local" runs the jobs as local processes
with submitit's local executor, the same path without a cluster (what the tests use).
"""
import re
from dataclasses import dataclass
from pathlib import Path

import submitit

from vlaos_core.config import Config, integer, one_of, positive, setting

KINDS = ("slurm", "local")
ERROR_LINE = re.compile(r"^[\w.]*(Error|Exception|Interrupt)\b")   # a traceback's last line


class SweepError(RuntimeError):
    """Some specs of a parallel or cluster sweep failed; the records of the others are written."""


@dataclass(frozen=True)
class Launcher(Config):
    kind: str = setting("slurm", one_of(KINDS))
    partition: str | None = None     # SLURM partition (None: the cluster's default)
    gpus_per_job: int = setting(0, integer(0))
    cpus_per_job: int = setting(2, positive)
    time_min: int = setting(120, positive)   # a job's time limit
    folder: str = "runs/jobs"        # submitit's logs and pickles, one folder per job

    def executor(self) -> submitit.AutoExecutor:
        executor = submitit.AutoExecutor(folder=Path(self.folder) / "%j", cluster=self.kind)
        params = {"timeout_min": self.time_min, "cpus_per_task": self.cpus_per_job, "name": "vlaos"}
        if self.kind == "slurm":
            params |= {"gpus_per_node": self.gpus_per_job, "slurm_partition": self.partition}
        executor.update_parameters(**{k: v for k, v in params.items() if v is not None})
        return executor


def cluster_runs(specs: list, run_one, launcher: Launcher):
    """Submit run_one(spec) for every spec; yield (spec, record) as jobs finish, then raise the failures."""
    if not specs:
        return
    executor = launcher.executor()
    with executor.batch():
        jobs = [executor.submit(run_one, spec) for spec in specs]
    spec_of = {id(job): spec for job, spec in zip(jobs, specs)}
    failed = []
    for job in submitit.helpers.as_completed(jobs, poll_frequency=1):
        spec = spec_of[id(job)]
        try:
            record = job.result()
        except Exception as error:   # the run raised (submitit wraps its traceback), or the job died
            lines = [line.strip() for line in str(error).splitlines()]
            raised = [line for line in lines if ERROR_LINE.match(line)]
            message = raised[-1] if raised else (lines or [""])[0]
            failed.append(f"{spec.label()} (job {job.job_id}, log {job.paths.stderr}): {message}")
            continue
        yield spec, record
    if failed:
        raise SweepError(f"{len(failed)} of {len(specs)} job(s) failed; rerun the same command to resubmit them:\n  "
                         + "\n  ".join(failed))
