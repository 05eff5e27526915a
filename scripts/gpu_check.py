"""The prepared GPU check: `python scripts/gpu_check.py [--out DIR]` on a machine with CUDA, in about 5 minutes.

1. the smoke notebooks end to end with every run on CUDA (`reproduce --profile smoke --device cuda`);
2. one short training run of A-S under bf16 autocast on CUDA, against the same run in fp32 on the CPU
   (samples/s of each, from the trainer's own log);
3. a 2-process DDP run over NCCL (`torchrun`), when two GPUs are visible.
Each step's outcome and time goes into one JSON line, the last line of stdout. Without CUDA it says so and
exits with 2. The CPU machines this kit is developed on have no GPU: the README says whether this has run.
"""
import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
TRAIN = ["--paradigm", "A", "--size", "S", "--batch-size", "64", "--no-progress"]


def run(command: list[str], timeout: int) -> dict:
    """Run a command from the repository root; {ok, seconds, and the last line of its output when it failed}."""
    start = time.perf_counter()
    try:
        done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"ok": False, "seconds": round(time.perf_counter() - start, 1), "error": f"timed out after {timeout} s"}
    out = {"ok": done.returncode == 0, "seconds": round(time.perf_counter() - start, 1)}
    if done.returncode:
        out["error"] = ((done.stderr or done.stdout).strip().splitlines() or ["(no output)"])[-1]
    return out


def samples_per_s(run_dir: Path) -> float | None:
    """The median samples/s over the trainer's log lines (metrics.jsonl) of a finished run."""
    path = run_dir / "metrics.jsonl"
    if not path.is_file():
        return None
    rates = sorted(json.loads(line)["samples_per_s"] for line in path.read_text().splitlines() if line)
    return round(rates[len(rates) // 2], 1) if rates else None


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python scripts/gpu_check.py", description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="working folder (default: a temporary one, removed afterwards)")
    parser.add_argument("--steps", type=int, default=60, help="training steps of the bf16 and CPU runs")
    args = parser.parse_args(argv)
    if not torch.cuda.is_available():
        print(json.dumps({"cuda": False, "error": "CUDA is not available on this machine; this check needs a GPU"}))
        return 2
    work = Path(args.out or tempfile.mkdtemp(prefix="vlaos-gpu-check-"))
    python = [sys.executable, "-m", "vlaos_core"]
    report = {"cuda": True, "device": torch.cuda.get_device_name(0), "gpus": torch.cuda.device_count(),
              "torch": torch.__version__}
    report["smoke_notebooks_cuda"] = run(python + ["reproduce", "--profile", "smoke", "--device", "cuda",
                                                   "--runs", str(work / "runs"), "--figures", str(work / "figures")],
                                         timeout=240)
    demos = work / "demos.hdf5"
    report["collect"] = run(python + ["collect", "--suite", "goal", "--demos-per-task", "4", "--out", str(demos),
                                      "--tasks", "goal/put_red_cube_in_bowl", "--no-progress"], timeout=120)
    common = python + ["train", "--data", str(demos), "--steps", str(args.steps)] + TRAIN
    report["train_bf16_cuda"] = run(common + ["--out", str(work / "cuda"), "--device", "cuda", "--bf16"], timeout=120)
    report["train_fp32_cpu"] = run(common + ["--out", str(work / "cpu"), "--device", "cpu"], timeout=300)
    cuda_rate, cpu_rate = samples_per_s(work / "cuda"), samples_per_s(work / "cpu")
    report["train_samples_per_s"] = {"cuda_bf16": cuda_rate, "cpu_fp32": cpu_rate,
                                     "ratio": round(cuda_rate / cpu_rate, 2) if cuda_rate and cpu_rate else None}
    if torch.cuda.device_count() >= 2:
        report["ddp_nccl_2_gpus"] = run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
                                         "-m", "vlaos_core"] + common[3:] + ["--out", str(work / "ddp"),
                                                                             "--device", "cuda", "--bf16"],
                                        timeout=180)
    else:
        report["ddp_nccl_2_gpus"] = {"ok": None, "skipped": "one GPU visible"}
    checks = [v for v in report.values() if isinstance(v, dict) and "ok" in v and v["ok"] is not None]
    report["passed"] = all(c["ok"] for c in checks)
    if not args.out:
        shutil.rmtree(work, ignore_errors=True)
    print(json.dumps(report))
    return 0 if report["passed"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
