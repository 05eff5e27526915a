"""`python -m vlaos_core bench model [--json]`: parameter counts, training and inference speed per paradigm.

For every paradigm (A, I-I, I-E, H) and planning set (L, V, IF, L+V+IF) at one size, on synthetic batches
shaped like the kit's batches (data/dataset.py; plan texts shaped like the annotator's, so sequence lengths are real):
  - trainable parameters per part and each head's ratio to the VLM (the paper keeps each head near 5%);
  - training samples/s over a few AdamW steps (the fastest step: the machine may be shared), and the FLOPs of
    one step (torch's FlopCounterMode), hence the achieved GFLOP/s and its fraction of the machine's peak,
    measured in the same run by timed large fp32 and bf16 matmuls;
  - inference ms per action chunk at batch 1 (fastest call) with the backbone / planning / action split.
    Untrained planning heads would stop at a random EOS, so generation here runs to the full plan length (what
    a trained model emits for these texts): the planning share is that of real plans.
The measuring is bench/measure.py's.
A readable table first; the last line is one JSON object.
"""
import argparse
import json
import time

from vlaos_core.spec import PLANNING_PARADIGMS, PLANS, REPRESENTATIONS

# Only what parsing needs is imported here (`--help` answers at once); torch and the models are imported by the
# command itself.
VARIANTS = [("A", ())] + [(p, plans) for p in PLANNING_PARADIGMS
                          for plans in [(plan,) for plan in PLANS] + [PLANS]]


def variant_name(paradigm, plans) -> str:
    return paradigm if not plans else f"{paradigm}/{'+'.join(plans)}"


def print_table(report: dict):
    peak = report["machine"]["peak_gflops_fp32"]
    print(f"device {report['machine']['device']}, threads {report['machine']['threads']}: peak matmul "
          f"{peak:.0f} GFLOP/s fp32, {report['machine']['peak_gflops_bf16']:.0f} GFLOP/s bf16 "
          f"(n={report['machine']['matmul_n']}); size {report['size']}, train batch {report['batch_size']}"
          + (f", model settings {report['model_settings']}" if report["model_settings"] else ""))
    header = (f"{'variant':<14}{'params':>10}{'vlm':>10}{'heads/vlm':>18}{'train s/s':>11}{'GFLOP/s':>9}"
              f"{'%peak':>7}{'step/A':>8}{'infer ms':>10}{'plan %':>8}")
    print(header)
    print("-" * len(header))
    for name, row in report["variants"].items():
        ratios = ",".join(f"{v:.0%}" for v in row["head_ratio_to_vlm"].values())
        print(f"{name:<14}{row['params']['total']:>10,}{row['params']['vlm']:>10,}{ratios:>18}"
              f"{row['train_samples_per_s']:>11.1f}{row['train_gflops']:>9.1f}"
              f"{100 * row['train_gflops'] / peak:>6.1f}%"
              + (f"{row['train_step_vs_A']:>7.2f}x" if "train_step_vs_A" in row else f"{'':>8}")
              + f"{row['infer_ms_per_chunk']:>10.1f}"
              f"{100 * row['planning_share']:>7.0f}%")
    parts = ["plan_" + r.name for r in REPRESENTATIONS.values()] + ["action_head | lowlevel", "point_encoder"]
    print(f"heads/vlm: trainable parameters of each head ({', '.join(parts)}, those present) over the VLM's")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m vlaos_core bench model", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print the report as JSON on the last line")
    parser.add_argument("--size", default="S", choices=("S", "B", "M", "L"))
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--train-steps", type=int, default=3, help="timed AdamW steps per variant")
    parser.add_argument("--infer-reps", type=int, default=3, help="timed predict_chunk calls per variant")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (the machine is shared)")
    parser.add_argument("--matmul-n", type=int, default=1024, help="side of the peak-throughput matmul")
    parser.add_argument("--point-cloud", type=int, default=0, metavar="N",
                        help="the 3D variants: every model also reads N points per observation (0: RGB only)")
    parser.add_argument("--variants", default="all",
                        help="comma list like A,I-E/L,H/L+V+IF (default: all 13)")
    parser.add_argument("--recipe", action="store_true",
                        help="build every variant as the profiles train it (profiles.RECIPE's model settings: the "
                             "VLM's keypoint token); default: the paper's architecture alone")
    parser.add_argument("--device", default="auto", help="cpu, cuda, or auto (CUDA when available)")
    args = parser.parse_args(argv)
    if args.batch_size < 1 or args.train_steps < 1 or args.infer_reps < 1:
        parser.error("--batch-size, --train-steps and --infer-reps must be >= 1")
    known = {variant_name(p, plans): (p, plans) for p, plans in VARIANTS}
    wanted = list(known) if args.variants == "all" else args.variants.split(",")
    unknown = [w for w in wanted if w not in known]
    if unknown:
        parser.error(f"unknown variant(s) {unknown}; expected names among {list(known)}")

    import torch

    from vlaos_core.bench.measure import bench_variant, peak_matmul_gflops
    from vlaos_core.experiment.profiles import RECIPE
    from vlaos_core.model.samples import sample_tokenizer
    torch.set_num_threads(args.threads)
    device = torch.device(("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device)
    tokenizer = sample_tokenizer()
    model_settings = RECIPE["model"] if args.recipe else {}
    report = {"size": args.size, "batch_size": args.batch_size, "image_size": args.image_size,
              "point_cloud": args.point_cloud, "model_settings": model_settings,
              "machine": {"device": str(device), "threads": torch.get_num_threads(), "matmul_n": args.matmul_n,
                          "peak_gflops_fp32": peak_matmul_gflops(device, torch.float32, args.matmul_n),
                          "peak_gflops_bf16": peak_matmul_gflops(device, torch.bfloat16, args.matmul_n)},
              "variants": {}}
    for name in wanted:
        start = time.perf_counter()
        report["variants"][name] = bench_variant(*known[name], args, tokenizer, device, model_settings)
        report["variants"][name]["bench_s"] = time.perf_counter() - start
        if not args.json:
            print(f"{name}: done in {report['variants'][name]['bench_s']:.1f} s")
    a_step = report["variants"].get("A", {}).get("train_step_ms")
    for row in report["variants"].values():
        row["train_fraction_of_peak_fp32"] = row["train_gflops"] / report["machine"]["peak_gflops_fp32"]
        if a_step:   # a step's cost as a multiple of A's, measured in the same run
            row["train_step_vs_A"] = row["train_step_ms"] / a_step
    print_table(report)
    if args.json:
        print(json.dumps(report, default=float))
    return 0
