"""The four VLA-OS paradigms, composed from one VLM, the planning heads and an action head.

    A    (ActionOnly)           VLM -> action head.
    I-I  (Integrated, implicit) A + planning heads trained as auxiliary losses; inference runs no planning head.
    I-E  (Integrated, explicit) the action head's layer l attends to [VLM kv_l ; each planning head's kv_l];
                                trained with teacher-forced plans, inference generates the plans first.
    H    (Hierarchical)         a high-level model (VLM + planning heads) and a separate low-level policy
                                (`lowlevel.py`) fed the plans and the high-level backbone's *detached* keys and
                                values: no gradient crosses. Trained on ground-truth plans, run on predicted ones.

Paradigms differ only by composition: `PlannerVLM` (VLM + any subset of the heads) is the shared trunk,
`IntegratedVLA` adds an action head to it (A, I-I, I-E), `HierarchicalVLA` pairs it with a `LowLevelPolicy`.
Losses: plan_weight * sum(plan losses) + action_weight * action loss; `forward` returns every part.
Actions are in the dataset's normalised space ([-1, 1]); `evaluate.policy.Policy` converts raw observations
and actions.
Paradigm "DP" is no VLA: `build_vla` builds the from-scratch Diffusion Policy baseline of Table 1
(`diffusion_policy.py`) with the config's data shape (chunk, n_hist, n_views, image_size, action and proprio
dimensions) and dropout.
"""
import statistics
import time
from dataclasses import dataclass, fields, replace

import torch
import torch.nn as nn

from vlaos_core.config import Config, boolean, integer, mapping, number, one_of, positive, setting
from vlaos_core.data.demos import KIT_ACTION_DIM, KIT_PROPRIO_DIM
from vlaos_core.data.visual_plan import VISUAL_KEYS, draw_visual_plan, parse_visual_plan
from vlaos_core.model.action_head import ACTION_HEADS, ActionHead, ActionHeadConfig, FrameKeypoints, ReadoutHead
from vlaos_core.model.backbone import VLM, VLMConfig, VLMOutput, vlm_contexts
from vlaos_core.model.diffusion_policy import DiffusionPolicy, DPConfig
from vlaos_core.model.lowlevel import LowLevelConfig, LowLevelPolicy
from vlaos_core.model.planning_heads import ForesightHead, ForesightHeadConfig, PlanHeadConfig, TokenPlanHead
from vlaos_core.model.point_encoder import POINT_TOKENS, PointEncoder, newest_cloud
from vlaos_core.model.reference import REFERENCE_HEADS
from vlaos_core.spec import (
    ACTION_LOSSES,
    PARADIGM_PARTS,
    PARADIGMS,
    REFERENCES,
    REPRESENTATIONS,
    SIZES,
    WITHOUT_PLANS,
    WITHOUT_VLM,
    ConfigError,
    parse_plans,
    plans_of_kind,
)


@dataclass
class VLAConfig(Config):
    paradigm: str = setting("A", one_of(PARADIGMS))
    plans: tuple = ()                # planning representations (spec.REPRESENTATIONS) for I-I / I-E / H; () for A
    size: str = setting("S", one_of(SIZES))                 # VLM size (VLMConfig.for_size)
    action_loss: str = setting("l1", one_of(ACTION_LOSSES))   # "l1" behaviour cloning or "flow" matching
    chunk: int = setting(8, positive)
    n_hist: int = setting(1, positive)
    n_views: int = setting(2, positive)
    image_size: int = setting(64, positive)
    # (the next two were added later: absent from to_dict while 0 / False, so earlier runs' configs match)
    point_cloud: int = setting(0, absent=0)   # points [N, 6] (xyz + rgb) of each observation the model reads; 0: RGB
    action_keypoints: bool = setting(False, absent=False)   # A / I-I / I-E: the VLM's keypoints
                                     # (vlm={"keypoints": K}) also go to the action head, one token per image
    action_dim: int = setting(KIT_ACTION_DIM, positive)     # the data's (DemoDataset.action_dim): train/build.py
    proprio_dim: int = setting(KIT_PROPRIO_DIM, positive)   # fills it in; the data's proprio_dim, likewise
    loc_grid: int = setting(16, positive)        # P: <loc_i> bins per image side
    head_dim: int = setting(64, positive)        # width of every head; one width for all sizes, as the paper's tables
    head_heads: int = setting(4, positive)
    lang_max_len: int = setting(96, integer(2))  # generation budget of the language plan (tokens, BOS/EOS included)
    visual_max_len: int = setting(64, integer(2))
    flow_steps: int = setting(10, positive)
    dropout: float = setting(0.1, number(0.0, 1.0, high_open=True))
    bsc_max_flip: float = setting(0.3, number(0.0, 0.5))   # Bitwise Self-Correction: a bit-flip probability
    plan_weight: float = setting(1.0, number(0.0))
    action_weight: float = setting(1.0, number(0.0))
    vlm: dict = setting({}, mapping)   # overrides for VLMConfig.for_size (e.g. n_layers, d_model)
    action_head: str = setting("transformer", one_of(ACTION_HEADS), absent="transformer")   # "mlp": ReadoutHead,
    # an instrument of bench learn's bisection (A, I-I; L1; model/action_head.py), not the paper's head
    direct_inputs: bool = setting(False, boolean, absent=False)   # with action_keypoints: the keypoint tokens and the
    # proprio also enter every action token's input (model/action_head.py), an instrument of bench learn's bisection
    reference_head: str = setting("mlp", one_of(REFERENCE_HEADS), absent="mlp")   # a reference policy reads its
    # inputs with its MLP, or (bench learn's bisection) with this config's action head (model/reference.py)

    def __post_init__(self):
        super().__post_init__()
        if isinstance(self.plans, str):      # a label: "L+V", "none" (spec.parse_plans' grammar)
            self.plans = parse_plans(self.plans)
        elif isinstance(self.plans, list):   # from JSON
            self.plans = tuple(self.plans)

    def validate(self) -> "VLAConfig":
        def fail(name, value, expected):
            raise ConfigError(f"VLAConfig.{name}={value!r}: expected {expected}")

        super().__post_init__()   # the fields' own rules again: a field may have been set since the config was made
        if not isinstance(self.plans, tuple):
            fail("plans", self.plans, f"a tuple of planning heads from {tuple(REPRESENTATIONS)}")
        for plan in self.plans:
            if plan not in REPRESENTATIONS:
                fail("plans", self.plans, f"planning heads from {tuple(REPRESENTATIONS)}, got unknown {plan!r}")
        if len(set(self.plans)) != len(self.plans):
            fail("plans", self.plans, "each planning head at most once")
        if self.paradigm in WITHOUT_PLANS and self.plans:
            fail("plans", self.plans, f"() for paradigm {self.paradigm!r} (it has no planning head)")
        if self.paradigm not in WITHOUT_PLANS and not self.plans:
            fail("plans", self.plans, f"a non-empty subset of {tuple(REPRESENTATIONS)} for paradigm "
                 f"{self.paradigm!r}")
        if isinstance(self.point_cloud, bool) or not isinstance(self.point_cloud, int) or \
                not (self.point_cloud == 0 or self.point_cloud >= POINT_TOKENS):
            fail("point_cloud", self.point_cloud, f"0 (RGB only) or a number of points >= {POINT_TOKENS} "
                 "(the point encoder's tokens)")
        if self.point_cloud and self.paradigm in WITHOUT_VLM:
            fail("point_cloud", self.point_cloud, f"0 for paradigm {self.paradigm!r} (only the VLAs read point clouds)")
        if not isinstance(self.action_keypoints, bool):
            fail("action_keypoints", self.action_keypoints, "True or False")
        parts = PARADIGM_PARTS[self.paradigm]
        if self.action_keypoints and not (parts.vlm and not parts.hierarchical):
            fail("action_keypoints", self.action_keypoints, f"False for paradigm {self.paradigm!r} (only the "
                 "integrated paradigms' action head reads the VLM's keypoints; H's low level has its own CNNs)")
        if self.action_head == "mlp" and (parts.explicit or parts.hierarchical or not parts.vlm
                                          or self.action_loss != "l1" or self.point_cloud):
            fail("action_head", self.action_head, "'transformer' unless the paradigm is A or I-I with action_loss "
                 "'l1' and no point cloud (the MLP reads the VLM's last token, the keypoints and the proprio)")
        if self.direct_inputs and (not self.action_keypoints or self.point_cloud or self.action_head != "transformer"):
            fail("direct_inputs", self.direct_inputs, "False unless action_keypoints is True with the transformer "
                 "action head and no point cloud (the keypoint tokens are what the action tokens read directly)")
        if self.reference_head != "mlp" and self.paradigm not in REFERENCES:
            fail("reference_head", self.reference_head, f"'mlp' for paradigm {self.paradigm!r} (it sets how a "
                 f"reference policy {REFERENCES} reads its inputs)")
        if self.action_keypoints and not self.vlm.get("keypoints"):
            fail("action_keypoints", self.action_keypoints, 'False, or the VLM\'s keypoints to hand over: '
                 'vlm={"keypoints": K} with K > 0')
        if self.image_size % self.loc_grid:
            fail("image_size", self.image_size, f"a multiple of loc_grid={self.loc_grid} (the loc-token bins)")
        if self.head_dim % self.head_heads:
            fail("head_dim", self.head_dim, f"a multiple of head_heads={self.head_heads}")
        return self

    @property
    def explicit(self) -> bool:
        return PARADIGM_PARTS[self.paradigm].explicit


def _merge_contexts(per_layer_lists):
    """[[ctx_l for l] for each source] -> [ctx sources of layer l for l]: sources concatenated per layer."""
    return [sum(layer_sources, []) for layer_sources in zip(*per_layer_lists, strict=True)]


def _as_lists(per_layer):
    """A per-layer list of single (k, v, mask) contexts -> a per-layer list of one-element context lists."""
    return [[ctx] for ctx in per_layer]


def _plan_args(plan: str, value) -> tuple:
    """A plan as its head's arguments: (goal image,) for an image plan, (ids, mask) for a token plan."""
    return (value,) if REPRESENTATIONS[plan].image else value


def vlm_config(cfg: VLAConfig, vocab_size: int) -> VLMConfig:
    """The VLM of cfg.size at cfg.image_size, with cfg.vlm's overrides (any VLMConfig field)."""
    unknown = sorted(set(cfg.vlm) - {f.name for f in fields(VLMConfig)})
    if unknown:
        raise ConfigError(f"VLAConfig.vlm has unknown key(s) {unknown}; expected VLMConfig fields")
    base = VLMConfig.for_size(cfg.size, image_size=cfg.image_size, vocab_size=vocab_size)
    return replace(base, **cfg.vlm)


class PlannerVLM(nn.Module):
    """The VLM and any subset of the planning heads: the trunk of every paradigm, and H's high-level model."""

    def __init__(self, cfg: VLAConfig, tokenizer, image_tokenizer=None):
        super().__init__()
        self.cfg = cfg
        self.tokenizer = tokenizer   # not a module: ids <-> text for generated plans
        self.vlm = VLM(vlm_config(cfg, tokenizer.vocab_size))
        n_layers, kv_dim = self.vlm.cfg.n_layers, self.vlm.kv_dim
        self.heads = nn.ModuleDict()
        for plan in cfg.plans:
            if REPRESENTATIONS[plan].image:
                if image_tokenizer is None:
                    raise ConfigError(f"VLAConfig.plans contains {plan!r}: build_vla needs image_tokenizer "
                                      "(a trained, frozen ImageTokenizer from train_image_tokenizer)")
                head_cfg = ForesightHeadConfig(n_layers=n_layers, dim=cfg.head_dim, n_heads=cfg.head_heads,
                                               bsc_max_flip=cfg.bsc_max_flip, dropout=cfg.dropout)
                self.heads[plan] = ForesightHead(head_cfg, [kv_dim], image_tokenizer)
            else:
                max_len = getattr(cfg, REPRESENTATIONS[plan].max_len)
                head_cfg = PlanHeadConfig(n_layers=n_layers, dim=cfg.head_dim, n_heads=cfg.head_heads,
                                          vocab_size=tokenizer.vocab_size, max_len=max_len, dropout=cfg.dropout)
                self.heads[plan] = TokenPlanHead(head_cfg, [kv_dim])

    def vlm_output(self, batch) -> VLMOutput:
        """Run the VLM on a batch (data/dataset.py's layout)."""
        images = batch["images"]
        b, t, v = images.shape[:3]
        return self.vlm(images.reshape(b, t * v, *images.shape[3:]), batch["text_ids"], batch["text_mask"])

    def encode(self, batch) -> list:
        """Run the VLM on a batch -> contexts_per_layer."""
        return vlm_contexts(self.vlm_output(batch))

    def plan_losses(self, contexts, plans: dict) -> tuple[dict, list]:
        """Teacher-forced plans -> ({plan: loss}, [each head's per-layer contexts]) in one pass per head."""
        losses, sources = {}, []
        for plan, head in self.heads.items():
            losses[plan], kv = head.loss_and_plan_contexts(contexts, *_plan_args(plan, plans[plan]))
            sources.append(_as_lists(kv))
        return losses, sources

    def generate_plans(self, contexts, stop_at_eos: bool = True) -> dict:
        """Greedy plans: {"L": (ids, mask), "V": (ids, mask), "IF": goal image [B,3,H,W]} for the active heads.

        stop_at_eos=False generates every plan to its full max_len (speed benchmarks of untrained heads).
        """
        eos_id = self.tokenizer.eos_id if stop_at_eos else -1   # -1: an id no token has
        plans = {}
        for plan, head in self.heads.items():
            if REPRESENTATIONS[plan].image:
                plans[plan] = head.generate(contexts)[1]
            else:
                plans[plan] = head.generate(contexts, self.tokenizer.bos_id, eos_id, head.cfg.max_len)
        return plans

    def plan_contexts(self, contexts, plans: dict) -> list:
        """Each head's own per-layer contexts for given plans (e.g. generated ones), one list per head."""
        return [_as_lists(head.plan_contexts(contexts, *_plan_args(plan, plans[plan])))
                for plan, head in self.heads.items()]


def ground_truth_plans(batch, plans) -> dict:
    """The batch's planning targets in the form generate_plans returns."""
    out = {}
    for plan in plans:
        if REPRESENTATIONS[plan].image:
            out[plan] = batch["goal_image"]
        else:
            name = REPRESENTATIONS[plan].name
            out[plan] = (batch[f"{name}_ids"], batch[f"{name}_mask"])
    return out


# state_dict prefixes of an integrated model's action side
ACTION_PARTS = ("action_head.", "point_encoder.", "frame_keypoints.")


def trunk_state(state: dict) -> dict:
    """An integrated model's state_dict without its action side: the VLM and planning heads (PlannerVLM's)."""
    return {k: v for k, v in state.items() if not k.startswith(ACTION_PARTS)}


def _now(device) -> float:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter()


class IntegratedVLA(PlannerVLM):
    """A, I-I and I-E: the trunk plus one action head; I-E's action head also sees the planning heads' kv."""

    def __init__(self, cfg: VLAConfig, tokenizer, image_tokenizer=None):
        super().__init__(cfg, tokenizer, image_tokenizer)
        context_dims = [self.vlm.kv_dim] + ([cfg.head_dim] * len(cfg.plans) if cfg.explicit else [])
        n_images = cfg.n_hist * cfg.n_views
        head_cfg = ActionHeadConfig(n_layers=self.vlm.cfg.n_layers, dim=cfg.head_dim, n_heads=cfg.head_heads,
                                    chunk=cfg.chunk, action_dim=cfg.action_dim, proprio_dim=cfg.proprio_dim,
                                    n_hist=cfg.n_hist, loss=cfg.action_loss, flow_steps=cfg.flow_steps,
                                    dropout=cfg.dropout, direct_tokens=n_images if cfg.direct_inputs else 0)
        self.action_head = ActionHead(head_cfg, context_dims) if cfg.action_head == "transformer" else \
            ReadoutHead(head_cfg, self.vlm.kv_dim, n_images if cfg.action_keypoints else 0)
        # The 3D input: the action head attends to the point tokens beside the VLM's keys and values.
        self.point_encoder = PointEncoder(cfg.head_dim) if cfg.point_cloud else None
        self.frame_keypoints = FrameKeypoints(self.vlm.cfg.keypoints, n_images, cfg.head_dim) \
            if cfg.action_keypoints else None
        self.last_timing = {}

    def observe(self, batch) -> tuple[list, torch.Tensor | None]:
        """Run the VLM -> (contexts_per_layer, [B, M, head_dim] tokens the action head reads beside them: the
        newest point cloud's, each image's keypoints; None when it reads the VLM only)."""
        out = self.vlm_output(batch)
        tokens = []
        if self.point_encoder:
            tokens.append(self.point_encoder(newest_cloud(batch, self.cfg.point_cloud)))
        if self.frame_keypoints:
            tokens.append(self.frame_keypoints(out.keypoints))
        return vlm_contexts(out), torch.cat(tokens, dim=1) if tokens else None

    def forward(self, batch) -> dict:
        contexts, observed = self.observe(batch)
        plan_losses, plan_sources = self.plan_losses(contexts, ground_truth_plans(batch, self.cfg.plans))
        action_contexts = _merge_contexts([contexts] + plan_sources) if self.cfg.explicit else contexts
        action_loss = self.action_head.loss(action_contexts, batch["proprio"], batch["actions"],
                                            batch["action_is_pad"], observed)
        return _combine(self.cfg, plan_losses, action_loss)

    @torch.no_grad()
    def predict_chunk(self, batch, plans: dict | None = None, stop_at_eos: bool = True) -> torch.Tensor:
        """Normalised actions [B, chunk, A] from an observation batch; I-E plans first, A and I-I never plan.

        plans: I-E only, plans to act on instead of generating them (generate_plans' form, e.g. ground truth).
        """
        device = batch["images"].device
        start = _now(device)
        contexts, observed = self.observe(batch)
        backbone_done = _now(device)
        action_contexts = contexts
        if self.cfg.explicit:
            if plans is None:
                plans = self.generate_plans(contexts, stop_at_eos)
            action_contexts = _merge_contexts([contexts] + self.plan_contexts(contexts, plans))
        planning_done = _now(device)
        actions = self.action_head.sample(action_contexts, batch["proprio"], observed)
        self.last_timing = _timing(start, backbone_done, planning_done, _now(device))
        self.last_plans = plans
        return actions


class HierarchicalVLA(nn.Module):
    """H: a high-level PlannerVLM and a low-level policy joined only by detached keys/values and plans."""

    def __init__(self, cfg: VLAConfig, tokenizer, image_tokenizer=None):
        super().__init__()
        self.cfg = cfg
        self.high = PlannerVLM(cfg, tokenizer, image_tokenizer)
        vlm = self.high.vlm
        low_cfg = LowLevelConfig(n_layers=vlm.cfg.n_layers, dim=cfg.head_dim, n_heads=cfg.head_heads,
                                 chunk=cfg.chunk, action_dim=cfg.action_dim, proprio_dim=cfg.proprio_dim,
                                 n_hist=cfg.n_hist, n_views=cfg.n_views, loss=cfg.action_loss,
                                 flow_steps=cfg.flow_steps, dropout=cfg.dropout, image_size=cfg.image_size,
                                 plans=cfg.plans, point_cloud=bool(cfg.point_cloud))
        self.low = LowLevelPolicy(low_cfg, vlm_kv_dim=vlm.kv_dim, text_dim=vlm.cfg.d_model)
        self.last_timing = {}

    def text_features(self, ids) -> torch.Tensor:
        """The high-level decoder's token embeddings of a plan, frozen for the low level (the frozen-LLM role)."""
        return self.high.vlm.decoder.embed(ids).detach()

    @torch.no_grad()
    def from_integrated(self, state: dict) -> "HierarchicalVLA":
        """Initialise the high-level model from a trained integrated model's state_dict (paper, appendix C)."""
        trunk = trunk_state(state)
        expected = set(self.high.state_dict())
        missing, unexpected = sorted(expected - set(trunk)), sorted(set(trunk) - expected)
        if missing or unexpected:
            raise ConfigError(f"from_integrated: the integrated state does not match H's high-level model "
                              f"(plans {self.cfg.plans}, size {self.cfg.size}); missing {missing[:5]}, "
                              f"unexpected {unexpected[:5]}: train the integrated model with the same plans and size")
        self.high.load_state_dict(trunk)
        return self

    def _low_inputs(self, batch, contexts, plans) -> dict:
        """Everything the low level sees besides the current images and proprio, detached from the high level."""
        inputs = {"vlm_contexts": [[(k.detach(), v.detach(), m) for k, v, m in layer] for layer in contexts]}
        if self.cfg.point_cloud:
            inputs["points"] = newest_cloud(batch, self.cfg.point_cloud)
        for plan, value in plans.items():   # each plan by its kind: one of each at most (LowLevelPolicy)
            kind = REPRESENTATIONS[plan].kind
            if kind == "text":
                inputs["text_features"], inputs["text_mask"] = self.text_features(value[0]), value[1]
            elif kind == "drawn":
                inputs["visual_plan_image"] = value
            else:
                inputs["goal_image"] = value.detach()
        return inputs

    def forward(self, batch) -> dict:
        contexts = self.high.encode(batch)
        plans = ground_truth_plans(batch, self.cfg.plans)
        plan_losses, _ = self.high.plan_losses(contexts, plans)
        for plan in plans_of_kind(self.low.cfg.plans, "drawn"):   # drawn here from its tokens if the batch lacks it
            plans[plan] = batch["visual_plan_image"] if "visual_plan_image" in batch else \
                self.draw_visual_plans(*plans[plan], contexts[0][0][0].device)
        action_loss = self.low.loss(batch["images"][:, -1], batch["proprio"], batch["actions"],
                                    batch["action_is_pad"], **self._low_inputs(batch, contexts, plans))
        return _combine(self.cfg, plan_losses, action_loss)

    @torch.no_grad()
    def predict_chunk(self, batch, plans: dict | None = None, stop_at_eos: bool = True) -> torch.Tensor:
        """Plans from the high level (visual plan drawn, goal image decoded), then the low level's actions.

        plans: plans to act on instead of generating them (generate_plans' form, e.g. ground truth).
        """
        device = batch["images"].device
        start = _now(device)
        contexts = self.high.encode(batch)
        backbone_done = _now(device)
        if plans is None:
            plans = self.high.generate_plans(contexts, stop_at_eos)
        self.last_plans, plans = plans, dict(plans)   # last_plans keeps the tokens, plans gets the drawing
        for plan in plans_of_kind(self.low.cfg.plans, "drawn"):
            plans[plan] = self.draw_visual_plans(*plans[plan], device)
        planning_done = _now(device)
        actions = self.low.sample(batch["images"][:, -1], batch["proprio"], **self._low_inputs(batch, contexts, plans))
        self.last_timing = _timing(start, backbone_done, planning_done, _now(device))
        return actions

    def draw_visual_plans(self, ids, mask, device) -> torch.Tensor:
        """Generated visual-plan token ids -> the plan drawn on a black canvas, float [B, 3, H, W] in [0, 1]."""

        canvases = []
        for row, row_mask in zip(ids.tolist(), mask.tolist()):
            plan = decode_visual_plan(self.high.tokenizer, [i for i, keep in zip(row, row_mask) if keep],
                                      self.cfg.loc_grid)
            canvases.append(torch.as_tensor(draw_visual_plan(plan, self.cfg.image_size, self.cfg.loc_grid)))
        return torch.stack(canvases).to(device).permute(0, 3, 1, 2).float() / 255.0


def decode_visual_plan(tokenizer, ids, loc_grid: int) -> dict:
    """Visual-plan token ids (generated or a label's) -> parse_visual_plan's dict, keeping whatever
    well-formed parts it finds."""
    text = tokenizer.decode(ids)
    for key in VISUAL_KEYS:   # the tokenizer lower-cases; the parser looks for the upper-case keys
        text = text.replace(key.lower(), key)
    return parse_visual_plan(text, loc_grid, strict=False)


def _combine(cfg: VLAConfig, plan_losses: dict, action_loss) -> dict:
    out = {REPRESENTATIONS[plan].name: loss for plan, loss in plan_losses.items()}
    out["action"] = action_loss
    total = cfg.action_weight * action_loss
    if plan_losses:
        total = total + cfg.plan_weight * sum(plan_losses.values())
    out["loss"] = total
    return out


def _timing(start, backbone_done, planning_done, end) -> dict:
    return {"backbone_ms": 1000 * (backbone_done - start), "planning_ms": 1000 * (planning_done - backbone_done),
            "action_ms": 1000 * (end - planning_done)}


TIMED_CALLS = 5   # predict_chunk calls timed after one warm-up; their median is kept


@torch.no_grad()
def time_chunk(model, batch, calls: int = TIMED_CALLS) -> dict:
    """Milliseconds of one action chunk at this batch: the median over `calls` predict_chunk calls after a
    warm-up, of the total and of each part the model times itself (last_timing: backbone, planning, action
    head; DP reports none)."""
    timings = []
    for call in range(calls + 1):
        start = _now(batch["images"].device)
        model.predict_chunk(batch)
        total = 1000 * (_now(batch["images"].device) - start)
        if call:   # call 0 warms up
            timings.append({"total_ms": total, **(getattr(model, "last_timing", None) or {})})
    return {key: statistics.median(t[key] for t in timings) for key in timings[0]}


def build_vla(cfg: VLAConfig, tokenizer, image_tokenizer=None) -> nn.Module:
    """The model of cfg.paradigm. Needs a trained, frozen ImageTokenizer when "IF" is planned."""
    cfg.validate()
    if cfg.paradigm in REFERENCES:
        raise ConfigError(f"VLAConfig.paradigm={cfg.paradigm!r} is a reference policy, built from its dataset (its "
                          "instructions, its privileged layout): expected train.build.build_run or "
                          "model.reference.build_reference")
    if cfg.paradigm == "DP":

        return DiffusionPolicy(DPConfig(chunk=cfg.chunk, n_hist=cfg.n_hist, n_views=cfg.n_views,
                                        image_size=cfg.image_size, action_dim=cfg.action_dim,
                                        proprio_dim=cfg.proprio_dim, dropout=cfg.dropout), tokenizer)
    if PARADIGM_PARTS[cfg.paradigm].hierarchical:
        return HierarchicalVLA(cfg, tokenizer, image_tokenizer)
    return IntegratedVLA(cfg, tokenizer, image_tokenizer)


def param_counts(model: nn.Module) -> dict:
    """Trainable parameters per part (frozen ones, e.g. the image tokenizer, listed apart), plus the total."""
    trunk = model.high if isinstance(model, HierarchicalVLA) else model
    parts = {"vlm": trunk.vlm}
    parts.update({f"plan_{REPRESENTATIONS[plan].name}": head for plan, head in trunk.heads.items()})
    parts["action_head" if isinstance(model, IntegratedVLA) else "lowlevel"] = (
        model.action_head if isinstance(model, IntegratedVLA) else model.low)
    point_encoder = getattr(model, "point_encoder", None) or getattr(getattr(model, "low", None), "point_encoder", None)
    if point_encoder is not None:   # shown on its own (H's lives in its low level: taken out of it below)
        parts["point_encoder"] = point_encoder
    if getattr(model, "frame_keypoints", None) is not None:
        parts["frame_keypoints"] = model.frame_keypoints
    counts = {name: sum(p.numel() for p in part.parameters() if p.requires_grad) for name, part in parts.items()}
    if "lowlevel" in counts and "point_encoder" in counts:
        counts["lowlevel"] -= counts["point_encoder"]   # every part once: the parts sum to the total
    counts["frozen"] = sum(p.numel() for p in model.parameters() if not p.requires_grad)
    counts["total"] = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return counts


def head_ratios(counts: dict) -> dict:
    """Each head's trainable parameters as a fraction of the VLM's (the paper keeps each near 5%)."""
    return {name: n / counts["vlm"] for name, n in counts.items() if name not in ("vlm", "frozen", "total")}
