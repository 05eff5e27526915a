"""The model family at a glance (notebook 00): parameters per size and part, and what each paradigm runs
to produce one action chunk.

    params = parameter_table()   # trainable parameters of each part per VLM size
    head_shares(params)          # each head as a percentage of the VLM
    inference_table()    # per paradigm: the parts one predict_chunk call runs, and how many sequential passes
    wiring("I-E")        # what a paradigm's parts read and which run at training / at inference (the figure's)

Both build real, untrained models (`build_vla`) with the bench's sample vocabulary (model/samples.py); the
kit's trained vocabulary changes the VLM's embedding count only. Pass counts are counted with forward hooks
on each part's first transformer layer during `predict_chunk`, so they are what the code does, not what a
diagram says: an autoregressive head runs once per generated token, the foresight head once per scale, a
flow-matching or diffusion action head once per integration step.
"""
import time

import pandas as pd
import torch
import torch.nn as nn

from vlaos_core.model.blocks import HeadBlock
from vlaos_core.model.image_tokenizer import ImageTokenizer, ImageTokenizerConfig
from vlaos_core.model.samples import SAMPLE_LANGUAGE, SAMPLE_VISUAL, inference_inputs, sample_tokenizer, synthetic_batch
from vlaos_core.model.vla import HierarchicalVLA, IntegratedVLA, VLAConfig, build_vla, param_counts
from vlaos_core.spec import PARADIGM_PARTS, PLANS, SIZES, plans_of_kind

PART_NAMES = {"vlm": "VLM", "plan_lang": "L head", "plan_visual": "V head", "plan_foresight": "IF head"}
INFERENCE_VARIANTS = (("A", ()), ("I-I", PLANS), ("I-E", PLANS), ("H", PLANS), ("DP", ()))


def _build(paradigm: str, plans, size: str, image_size: int, tokenizer, **overrides):
    cfg = VLAConfig(paradigm=paradigm, plans=plans, size=size, image_size=image_size,
                    lang_max_len=len(tokenizer.encode(SAMPLE_LANGUAGE)),
                    visual_max_len=len(tokenizer.encode(SAMPLE_VISUAL)), **overrides)
    image_tokenizer = (ImageTokenizer(ImageTokenizerConfig(image_size=image_size)).freeze()
                       if plans_of_kind(plans, "image") else None)
    torch.manual_seed(0)
    return cfg, build_vla(cfg, tokenizer, image_tokenizer)


def parameter_table(sizes=SIZES, image_size: int = 64) -> pd.DataFrame:
    """Trainable parameters, one row per part and one column per VLM size: the VLM, each planning head, the
    action head of A / I-I and of I-E (wider: it also reads the planning heads' keys/values) and H's
    low-level policy."""
    tokenizer = sample_tokenizer()
    columns = {}
    for size in sizes:
        counts = {}
        for paradigm in ("A", "I-E", "H"):
            _, model = _build(paradigm, PLANS if PARADIGM_PARTS[paradigm].planning else (), size, image_size,
                              tokenizer)
            for part, n in param_counts(model).items():
                if part in PART_NAMES:
                    counts[PART_NAMES[part]] = n
                elif part == "action_head":
                    counts[f"action head ({'A, I-I' if paradigm == 'A' else 'I-E'})"] = n
                elif part == "lowlevel":
                    counts["low-level policy (H)"] = n
        columns[size] = counts
    table = pd.DataFrame(columns)
    table.index.name = "part"
    return table


def head_shares(params: pd.DataFrame) -> pd.DataFrame:
    """Each head's parameters as a percentage of the VLM's, per size (the paper keeps every head near 5%)."""
    return (100 * params.drop(index="VLM") / params.loc["VLM"]).round(1)


def _passes_to_count(model: nn.Module) -> dict[str, nn.Module]:
    """Per part, the module whose every call is one sequential pass through that part."""
    def first_qkv(module):   # runs once per pass, teacher-forced (HeadBlock.forward) or generating (step)
        blocks = [m for m in module.modules() if isinstance(m, HeadBlock)]
        return blocks[0].qkv if blocks else module.mlp   # no attention: the MLP of ReadoutHead

    if isinstance(model, (IntegratedVLA, HierarchicalVLA)):
        trunk = model.high if isinstance(model, HierarchicalVLA) else model
        parts = {"VLM": trunk.vlm}
        parts.update({f"{plan} head": first_qkv(head) for plan, head in trunk.heads.items()})
        if isinstance(model, IntegratedVLA):
            parts["action head"] = first_qkv(model.action_head)
        else:
            parts["low-level encoder"] = first_qkv(model.low.encoder)
            parts["low-level action head"] = first_qkv(model.low.decoder)
        return parts
    return {"image encoders": model.view_encoders[0], "denoiser": first_qkv(model.blocks)}


def inference_table(size: str = "S", image_size: int = 64, variants=INFERENCE_VARIANTS) -> pd.DataFrame:
    """Per paradigm (with all three planning heads where it has them): which parts one `predict_chunk` call
    runs, in order, with the number of sequential passes of each; the planning heads it carries but skips;
    its parameter count, and the latency of an untrained model on this machine at batch 1 (plans generated
    to their full length, as trained heads would for the sample texts)."""
    tokenizer = sample_tokenizer()
    rows = []
    for paradigm, plans in variants:
        cfg, model = _build(paradigm, plans, size, image_size, tokenizer)
        model.eval()
        obs = inference_inputs(synthetic_batch(cfg, tokenizer, 1))
        calls, order, hooks = {}, [], []
        for name, module in _passes_to_count(model).items():
            def count(*_, name=name):
                calls[name] = calls.get(name, 0) + 1
                if name not in order:
                    order.append(name)
            hooks.append(module.register_forward_hook(count))
        kwargs = {} if paradigm == "DP" else {"stop_at_eos": False}
        model.predict_chunk(obs, **kwargs)            # warm-up; the hooks count this call
        for hook in hooks:
            hook.remove()
        start = time.perf_counter()
        model.predict_chunk(obs, **kwargs)
        latency_ms = 1000 * (time.perf_counter() - start)
        timing = getattr(model, "last_timing", {})
        skipped = [name for name in _passes_to_count(model) if name not in calls]
        rows.append({"paradigm": paradigm, "plans": "+".join(plans) or "none",
                     "runs at inference (sequential passes)": " -> ".join(f"{n} x{calls[n]}" for n in order),
                     "trained but not run": ", ".join(skipped) or "-",
                     "parameters": param_counts(model)["total"] if paradigm != "DP" else
                     sum(p.numel() for p in model.parameters() if p.requires_grad),
                     "latency ms (untrained)": round(latency_ms, 1),
                     "planning ms": round(timing.get("planning_ms", 0.0), 1)})
    return pd.DataFrame(rows)


PLAN_INPUTS_OF_LOW_LEVEL = {"L": "language plan (frozen text features)", "V": "visual plan drawn on the image",
                            "IF": "goal image"}


def _parts_run(model: nn.Module, call) -> list[str]:
    """The parts (_passes_to_count's) that `call()` runs, in the order they first run."""
    order, hooks = [], []
    for name, module in _passes_to_count(model).items():
        hooks.append(module.register_forward_hook(lambda *_, name=name: order.append(name) if name not in order
                                                  else None))
    try:
        call()
    finally:
        for hook in hooks:
            hook.remove()
    return order


def wiring(paradigm: str, plans=PLANS, size: str = "S", image_size: int = 64, **overrides) -> dict:
    """What the paradigm's real model (build_vla, untrained) is made of, read from the model itself:
    the VLM's input sequence, the parts a training step runs and those one predict_chunk call runs (hooks),
    what the action head reads (its per-layer contexts: the VLM's keys/values, and for I-E each planning head's)
    and, for H, what the low level is fed from the high level. notebook 00's paradigm figure draws it.
    `overrides`: VLAConfig fields, e.g. the recipe's vlm={"keypoints": 32}."""
    plans = tuple(plans) if PARADIGM_PARTS[paradigm].planning else ()
    tokenizer = sample_tokenizer()
    cfg, model = _build(paradigm, plans, size, image_size, tokenizer, **overrides)
    batch = synthetic_batch(cfg, tokenizer, 2)
    trunk = model.high if isinstance(model, HierarchicalVLA) else model
    model.train()
    trained = _parts_run(model, lambda: model(batch))
    model.eval()
    with torch.no_grad():
        run = _parts_run(model, lambda: model.predict_chunk(inference_inputs(batch), stop_at_eos=False))
    vlm = trunk.vlm.cfg
    sequence = [("BOS", 1), (f"{cfg.n_views} images x {vlm.tokens_per_image} tokens",
                             cfg.n_views * vlm.tokens_per_image),
                ("instruction", int(batch["text_mask"][0].sum()) - 1)]
    if isinstance(model, IntegratedVLA):
        reads = ["VLM keys/values"] + ([f"{p} head keys/values" for p in trunk.heads]
                                       if len(model.action_head.context_dims) > 1 else [])
        fed = []
    else:
        reads = ["VLM keys/values (detached)"]
        fed = [PLAN_INPUTS_OF_LOW_LEVEL[p] for p in model.low.cfg.plans]
    heads = list(trunk.heads)
    return {"paradigm": paradigm, "sequence": sequence, "heads": heads,
            "generated": [p for p in heads if f"{p} head" in run],
            "loss_only": [p for p in heads if f"{p} head" in trained and f"{p} head" not in run],
            "action_reads": reads, "low_level_fed": fed,
            "action_part": "action head" if isinstance(model, IntegratedVLA) else "low-level policy",
            "trained": trained, "run_at_inference": run}
