"""What `bench model` and `bench learn` measure with: the machine's peak matmul throughput, a call's FLOPs
(torch's FlopCounterMode), and one paradigm x planning set's parameters, training speed and inference time on
synthetic batches shaped like the kit's (model/samples.py).
"""
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from vlaos_core.model.image_tokenizer import ImageTokenizer, ImageTokenizerConfig
from vlaos_core.model.samples import SAMPLE_LANGUAGE, SAMPLE_VISUAL, inference_inputs, synthetic_batch
from vlaos_core.model.vla import VLAConfig, build_vla, head_ratios, param_counts
from vlaos_core.spec import plans_of_kind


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


def bench_variant(paradigm, plans, args, tokenizer, device, model_settings: dict | None = None) -> dict:
    """One variant's report; model_settings: VLAConfig fields every variant is built with (e.g. RECIPE's)."""
    torch.manual_seed(0)
    image_tokenizer = ImageTokenizer(ImageTokenizerConfig(image_size=args.image_size)).freeze()
    cfg = VLAConfig(paradigm=paradigm, plans=plans, size=args.size, image_size=args.image_size,
                    n_views=2, n_hist=1, chunk=8, point_cloud=args.point_cloud,
                    lang_max_len=len(tokenizer.encode(SAMPLE_LANGUAGE)),
                    visual_max_len=len(tokenizer.encode(SAMPLE_VISUAL)), **(model_settings or {}))
    model = build_vla(cfg, tokenizer, image_tokenizer if plans_of_kind(plans, "image") else None).to(device)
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
