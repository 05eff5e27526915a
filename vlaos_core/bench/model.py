"""`python -m vlaos_core bench model [--json]`: parameter counts, training and inference speed per paradigm.

For every paradigm (A, I-I, I-E, H) and planning set (L, V, IF, L+V+IF) at one size, on synthetic batches
shaped like the kit's batches (data/dataset.py; plan texts shaped like the annotator's, so sequence lengths are real):
  - trainable parameters per part and each head's ratio to the VLM (the paper keeps each head near 5%);
  - training samples/s over a few AdamW steps (the fastest step: the machine may be shared), and the FLOPs of one
    step (torch's FlopCounterMode), hence the
    achieved GFLOP/s and its fraction of the machine's peak, measured in the same run by timed large fp32 and
    bf16 matmuls;
  - inference ms per action chunk at batch 1 (fastest call) with the backbone / planning / action split. Untrained
    planning
    heads would stop at a random EOS, so generation here runs to the full plan length (what a trained model
    emits for these texts): the planning share is that of real plans.
A readable table first; the last line is one JSON object.
"""
import argparse
import json
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from vlaos_core.model.image_tokenizer import ImageTokenizer, ImageTokenizerConfig
from vlaos_core.model.samples import SAMPLE_LANGUAGE, SAMPLE_VISUAL, inference_inputs, sample_tokenizer, synthetic_batch
from vlaos_core.model.vla import PLAN_NAMES, VLAConfig, build_vla, head_ratios, param_counts

VARIANTS = [("A", ())] + [(p, plans) for p in ("I-I", "I-E", "H")
                          for plans in (("L",), ("V",), ("IF",), ("L", "V", "IF"))]


def to_device(batch: dict, device) -> dict:
    return {k: v.to(device) for k, v in batch.items()}


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def peak_matmul_gflops(device, dtype, n: int, reps: int = 5) -> float:
    """Best of `reps` timed n^3 matmuls, in GFLOP/s."""
    a = torch.randn(n, n, device=device, dtype=dtype)
    b = torch.randn(n, n, device=device, dtype=dtype)
    a @ b
    best = float("inf")
    for _ in range(reps):
        _sync(device)
        start = time.perf_counter()
        a @ b
        _sync(device)
        best = min(best, time.perf_counter() - start)
    return 2 * n ** 3 / best / 1e9


def count_flops(fn) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def bench_variant(paradigm, plans, args, tokenizer, device) -> dict:
    torch.manual_seed(0)
    image_tokenizer = ImageTokenizer(ImageTokenizerConfig(image_size=args.image_size)).freeze()
    cfg = VLAConfig(paradigm=paradigm, plans=plans, size=args.size, image_size=args.image_size,
                    n_views=2, n_hist=1, chunk=8, point_cloud=args.point_cloud,
                    lang_max_len=len(tokenizer.encode(SAMPLE_LANGUAGE)),
                    visual_max_len=len(tokenizer.encode(SAMPLE_VISUAL)))
    model = build_vla(cfg, tokenizer, image_tokenizer if "IF" in plans else None).to(device)
    counts = param_counts(model)
    batch = to_device(synthetic_batch(cfg, tokenizer, args.batch_size), device)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)

    def train_step():
        loss = model(batch)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    model.train()
    train_flops = count_flops(lambda: model(batch)["loss"].backward())
    train_step()                                    # warm-up: allocator, optimiser state
    step_times = []
    for _ in range(args.train_steps):
        _sync(device)
        start = time.perf_counter()
        train_step()
        _sync(device)
        step_times.append(time.perf_counter() - start)
    step_s = min(step_times)

    model.eval()
    obs = inference_inputs(to_device(synthetic_batch(cfg, tokenizer, 1), device))
    full_length = {"stop_at_eos": False}
    infer_flops = count_flops(lambda: model.predict_chunk(obs, **full_length))
    timings = []
    for _ in range(args.infer_reps + 1):
        model.predict_chunk(obs, **full_length)
        timings.append(dict(model.last_timing))
    best = min(timings[1:], key=lambda t: sum(t.values()))   # the first call warms up; fastest of the rest
    total_ms = sum(best.values())
    return {"paradigm": paradigm, "plans": list(plans), "params": counts,
            "head_ratio_to_vlm": {k: round(v, 4) for k, v in head_ratios(counts).items()},
            "train_samples_per_s": args.batch_size / step_s, "train_step_ms": 1000 * step_s,
            "train_gflop_per_step": train_flops / 1e9, "train_gflops": train_flops / step_s / 1e9,
            "infer_ms_per_chunk": total_ms, **{f"infer_{k}": v for k, v in best.items()},
            "planning_share": best["planning_ms"] / total_ms if total_ms else 0.0,
            "infer_gflop_per_chunk": infer_flops / 1e9, "infer_gflops": infer_flops / (total_ms / 1000) / 1e9}


def variant_name(paradigm, plans) -> str:
    return paradigm if not plans else f"{paradigm}/{'+'.join(plans)}"


def print_table(report: dict):
    peak = report["machine"]["peak_gflops_fp32"]
    print(f"device {report['machine']['device']}, threads {report['machine']['threads']}: peak matmul "
          f"{peak:.0f} GFLOP/s fp32, {report['machine']['peak_gflops_bf16']:.0f} GFLOP/s bf16 "
          f"(n={report['machine']['matmul_n']}); size {report['size']}, train batch {report['batch_size']}")
    header = (f"{'variant':<14}{'params':>10}{'vlm':>10}{'heads/vlm':>18}{'train s/s':>11}{'GFLOP/s':>9}"
              f"{'%peak':>7}{'infer ms':>10}{'plan %':>8}")
    print(header)
    print("-" * len(header))
    for name, row in report["variants"].items():
        ratios = ",".join(f"{v:.0%}" for v in row["head_ratio_to_vlm"].values())
        print(f"{name:<14}{row['params']['total']:>10,}{row['params']['vlm']:>10,}{ratios:>18}"
              f"{row['train_samples_per_s']:>11.1f}{row['train_gflops']:>9.1f}"
              f"{100 * row['train_gflops'] / peak:>6.1f}%{row['infer_ms_per_chunk']:>10.1f}"
              f"{100 * row['planning_share']:>7.0f}%")
    print("heads/vlm: trainable parameters of each head (" + ", ".join(
        f"{k}" for k in ["plan_" + v for v in PLAN_NAMES.values()] + ["action_head | lowlevel", "point_encoder"]) +
        ", those present) over the VLM's")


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
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args(argv)
    if args.batch_size < 1 or args.train_steps < 1 or args.infer_reps < 1:
        parser.error("--batch-size, --train-steps and --infer-reps must be >= 1")
    known = {variant_name(p, plans): (p, plans) for p, plans in VARIANTS}
    wanted = list(known) if args.variants == "all" else args.variants.split(",")
    unknown = [w for w in wanted if w not in known]
    if unknown:
        parser.error(f"unknown variant(s) {unknown}; expected names among {list(known)}")

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    tokenizer = sample_tokenizer()
    report = {"size": args.size, "batch_size": args.batch_size, "image_size": args.image_size,
              "point_cloud": args.point_cloud,
              "machine": {"device": str(device), "threads": torch.get_num_threads(), "matmul_n": args.matmul_n,
                          "peak_gflops_fp32": peak_matmul_gflops(device, torch.float32, args.matmul_n),
                          "peak_gflops_bf16": peak_matmul_gflops(device, torch.bfloat16, args.matmul_n)},
              "variants": {}}
    for name in wanted:
        start = time.perf_counter()
        report["variants"][name] = bench_variant(*known[name], args, tokenizer, device)
        report["variants"][name]["bench_s"] = time.perf_counter() - start
        if not args.json:
            print(f"{name}: done in {report['variants'][name]['bench_s']:.1f} s")
    for row in report["variants"].values():
        row["train_fraction_of_peak_fp32"] = row["train_gflops"] / report["machine"]["peak_gflops_fp32"]
    print_table(report)
    if args.json:
        print(json.dumps(report, default=float))
    return 0
