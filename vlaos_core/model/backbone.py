"""The VLM backbone: two vision encoders (ensemble) -> MLP projector -> a Qwen2.5-style decoder.

Prismatic-style, as VLA-OS uses it: each image is encoded by two *different* encoders that play the roles of
DINOv2 and SigLIP (here a patch ViT and a strided conv stem, both giving the same token grid), their features
are concatenated per image token and projected into the decoder width (`keypoints` > 0 adds a third encoder,
spatial-softmax keypoints as a plain pixel policy reads a frame, as one more token per image). The decoder sees
[BOS, image tokens of image 1..N, instruction tokens], causally (or, with `prefix_attention`, every token
seeing every other, as PaliGemma's prefix), and every layer's keys/values (RoPE applied) are returned for the
heads (`vlm_contexts`).

Sizes S/B/M/L shrink Qwen2.5 0.5B/1.5B/3B/7B keeping its shape of growth:
    Qwen2.5  layers 24/28/36/28   hidden 896/1536/2048/3584 (x1, 1.71, 2.29, 4)   heads 14/12/16/28  kv 2/2/2/4
    kit      layers  4/5/6/5      hidden 128/224/288/512    (x1, 1.75, 2.25, 4)   heads  4/8/8/16    kv 2/2/2/4
with Qwen2.5's ~5.5x SwiGLU width, q/k/v bias, RMSNorm, RoPE and tied embeddings. As in the paper, the vision
encoders are the same for every size; only the projector's output width follows the decoder.

`VLMConfig(decoder="hf", hf_config={...})` swaps the kit decoder for a randomly initialised Hugging Face causal LM
(Qwen2 by default, any decoder-only `model_type` transformers knows), built offline; keys/values come from its
cache. A key the user sets in hf_config, under the HF name or the model's own alias (gpt2's n_embd), always
wins over the kit's field; the kit's fields fill in the rest. The key/value head count and head dimension are
read from the built model's cache (MHA models such as gpt2 ignore num_key_value_heads; qwen3 and gemma have
their own head_dim), a special token id outside the vocabulary that the user did not set is dropped, and a
model that returns no cache or lets a position see later ones is refused as not causal.
"""
import dataclasses
from dataclasses import dataclass, field

import torch
import torch.nn as nn

from vlaos_core.atomic import atomic_write
from vlaos_core.config import Config, setting
from vlaos_core.model.blocks import (
    KeypointEncoder,
    RMSNorm,
    SwiGLU,
    apply_rope,
    attention,
    merge_heads,
    rope_tables,
    split_heads,
)
from vlaos_core.spec import SIZES, ConfigError

# spec.SIZES -> (n_layers, d_model, n_heads, n_kv_heads, mlp_hidden)
DECODER_SHAPES = {
    "S": (4, 128, 4, 2, 704),
    "B": (5, 224, 8, 2, 1280),
    "M": (6, 288, 8, 2, 1536),
    "L": (5, 512, 16, 4, 2816),
}
# Kit config fields -> the Hugging Face config keys that mean the same thing.
HF_KEYS = {"d_model": "hidden_size", "n_layers": "num_hidden_layers", "n_heads": "num_attention_heads",
           "n_kv_heads": "num_key_value_heads", "mlp_hidden": "intermediate_size", "vocab_size": "vocab_size"}
HF_DEFAULT_TYPE = "qwen2"
HF_SPECIAL_IDS = ("pad_token_id", "bos_token_id", "eos_token_id")


def _transformers():
    try:
        import transformers
    except ImportError:
        raise ImportError("pip install transformers to use decoder='hf'") from None
    return transformers


def _hf_config_class(model_type: str):
    transformers = _transformers()
    if model_type not in transformers.CONFIG_MAPPING:
        raise ValueError(f"hf_config model_type={model_type!r} is not a model type transformers "
                         f"{transformers.__version__} knows; expected a causal LM type such as qwen2, llama or gpt2")
    return transformers.CONFIG_MAPPING[model_type]


def _hf_user_keys(hf_config: dict) -> dict:
    """hf_config with the model's own aliases renamed to the common HF names (gpt2: n_embd -> hidden_size)."""
    alias_of = getattr(_hf_config_class(hf_config.get("model_type", HF_DEFAULT_TYPE)), "attribute_map", {})
    common = {own: name for name, own in alias_of.items()}
    return {common.get(k, k): v for k, v in hf_config.items()}


@dataclass
class VLMConfig(Config):
    size: str = "S"
    image_size: int = 64
    patch: int = 16              # both encoders emit an (image_size / patch)^2 token grid
    max_images: int = 8          # views x history per sample (one learned embedding each)
    vit_dim: int = 96            # DINOv2-role encoder: patch ViT
    vit_layers: int = 2
    vit_heads: int = 4
    conv_dim: int = 96           # SigLIP-role encoder: strided conv stem
    keypoints: int = 0           # > 0: a third encoder, spatial-softmax keypoints, one more token per image
    patches: bool = setting(True, absent=True)   # False: no ViT / conv patch tokens, each image is its
                                                 # keypoint token alone (absent from to_dict while True: added later)
    prefix_attention: bool = setting(False, absent=False)   # True: images and instruction attend both ways
    # (PaliGemma's prefix-LM), so image tokens see the instruction; False: causal, as Qwen. Captions train causal
    n_layers: int = 4
    d_model: int = 128
    n_heads: int = 4
    n_kv_heads: int = 2
    mlp_hidden: int = 704
    vocab_size: int = 1024       # set to tokenizer.vocab_size
    rope_base: float = 10000.0
    norm_eps: float = 1e-6
    decoder: str = "kit"         # "kit" or "hf"
    hf_config: dict = field(default_factory=dict)

    @classmethod
    def for_size(cls, size: str, **overrides) -> "VLMConfig":
        if size not in SIZES:
            raise ConfigError(f"VLMConfig size must be one of {list(SIZES)}, got {size!r}")
        n_layers, d_model, n_heads, n_kv_heads, mlp_hidden = DECODER_SHAPES[size]
        return cls(size=size, n_layers=n_layers, d_model=d_model, n_heads=n_heads, n_kv_heads=n_kv_heads,
                   mlp_hidden=mlp_hidden, **overrides)

    @property
    def head_dim(self) -> int:
        return self.d_model // self.n_heads

    @property
    def patch_tokens(self) -> int:
        return (self.image_size // self.patch) ** 2

    @property
    def tokens_per_image(self) -> int:
        return self.patch_tokens * self.patches + (self.keypoints > 0)

    def resolved(self) -> "VLMConfig":
        """For decoder="hf": the kit fields overwritten by any matching key the user put in hf_config."""
        if self.decoder != "hf":
            return self
        user = _hf_user_keys(self.hf_config)
        return dataclasses.replace(self, **{f: user[k] for f, k in HF_KEYS.items() if k in user})

    def hf_config_dict(self) -> dict:
        """The kwargs of the HF config: the kit's defaults for what the user left out, then hf_config as given
        (a default is left out when the user set the same key under the model's alias, e.g. gpt2's n_embd)."""
        user = _hf_user_keys(self.hf_config)
        base = {"model_type": HF_DEFAULT_TYPE, "tie_word_embeddings": True, "rms_norm_eps": self.norm_eps,
                "max_position_embeddings": 4096, **{k: getattr(self, f) for f, k in HF_KEYS.items()}}
        return {k: v for k, v in base.items() if k not in user} | self.hf_config

    def validate(self) -> "VLMConfig":
        def need(ok, name, expected):
            if not ok:
                raise ValueError(f"VLMConfig.{name} = {getattr(self, name)!r}: expected {expected}")
        need(self.decoder in ("kit", "hf"), "decoder", '"kit" or "hf"')
        need(self.patch >= 4 and self.patch & (self.patch - 1) == 0, "patch",
             "a power of two >= 4 (the conv encoder's 4x4 stem, then halving stages)")
        need(self.image_size % self.patch == 0, "image_size", f"a multiple of patch ({self.patch})")
        need(self.max_images >= 1, "max_images", "at least 1")
        need(self.vit_dim % self.vit_heads == 0, "vit_dim", f"a multiple of vit_heads ({self.vit_heads})")
        need(self.conv_dim >= 8, "conv_dim", "at least 8")
        need(isinstance(self.keypoints, int) and self.keypoints >= 0, "keypoints", "an integer >= 0 (0: none)")
        need(isinstance(self.patches, bool) and (self.patches or self.keypoints > 0), "patches",
             "True, or False with keypoints > 0 (an image needs at least one token)")
        need(isinstance(self.prefix_attention, bool) and not (self.prefix_attention and self.decoder == "hf"),
             "prefix_attention", 'True or False, and False with decoder="hf" (a causal LM)')
        if self.decoder == "kit":   # an HF config checks its own attention shape (and may ignore n_kv_heads)
            need(self.d_model % self.n_heads == 0, "d_model", f"a multiple of n_heads ({self.n_heads})")
            need(self.head_dim % 2 == 0, "d_model", "d_model / n_heads even (RoPE rotates pairs)")
            need(self.n_kv_heads >= 1 and self.n_heads % self.n_kv_heads == 0, "n_kv_heads",
                 f"a divisor of n_heads ({self.n_heads})")
        need(self.vocab_size >= 5, "vocab_size", "the tokenizer's vocab_size (at least the 4 specials + 1)")
        return self


@dataclass
class VLMOutput:
    kv: list            # per decoder layer (k, v), each [B, n_kv_heads, T, head_dim], RoPE applied
    mask: torch.Tensor  # bool [B, T], True = a real token
    hidden: torch.Tensor  # [B, T, d_model], last layer after the final norm
    image_tokens: int   # image tokens after BOS: text token j >= 1 sits at position image_tokens + j
    keypoints: torch.Tensor | None = None   # [B, N, 2 * keypoints]: each image's (y, x) per map; None without


class ViTEncoder(nn.Module):
    """DINOv2 role: non-overlapping patches, learned positions, a few pre-norm transformer layers."""

    def __init__(self, cfg: VLMConfig):
        super().__init__()
        self.patchify = nn.Conv2d(3, cfg.vit_dim, cfg.patch, stride=cfg.patch)
        self.pos = nn.Parameter(torch.randn(1, cfg.patch_tokens, cfg.vit_dim) * 0.02)
        layer = nn.TransformerEncoderLayer(cfg.vit_dim, cfg.vit_heads, 4 * cfg.vit_dim, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.layers = nn.TransformerEncoder(layer, cfg.vit_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.vit_dim)

    def forward(self, x):  # [B, 3, H, W] -> [B, tokens, vit_dim]
        return self.norm(self.layers(self.patchify(x).flatten(2).transpose(1, 2) + self.pos))


class ConvEncoder(nn.Module):
    """SigLIP role, with a different inductive bias: a 4x4 stem, then local 3x3 convolutions that halve the
    resolution per stage until one cell per patch (a full-resolution stem cost 6x more on a CPU)."""

    def __init__(self, cfg: VLMConfig):
        super().__init__()
        n_stages = cfg.patch.bit_length() - 3  # the stem already divides by 4
        width = max(8, cfg.conv_dim >> n_stages)
        layers = [nn.Conv2d(3, width, 4, stride=4), nn.GroupNorm(1, width), nn.GELU()]
        for _ in range(n_stages):
            c = min(2 * width, cfg.conv_dim)  # doubling from conv_dim >> n_stages ends at conv_dim
            layers += [nn.Conv2d(width, c, 3, stride=2, padding=1), nn.GroupNorm(1, c), nn.GELU(),
                       nn.Conv2d(c, c, 3, padding=1), nn.GroupNorm(1, c), nn.GELU()]
            width = c
        self.stages = nn.Sequential(*layers)

    def forward(self, x):  # [B, 3, H, W] -> [B, tokens, conv_dim]
        return self.stages(x).flatten(2).transpose(1, 2)


class DecoderLayer(nn.Module):
    """One Qwen2 layer: pre-RMSNorm, GQA with biased q/k/v and RoPE, SwiGLU MLP."""

    def __init__(self, cfg: VLMConfig):
        super().__init__()
        self.n_heads, self.n_kv_heads = cfg.n_heads, cfg.n_kv_heads
        kv_dim = cfg.n_kv_heads * cfg.head_dim
        self.norm1 = RMSNorm(cfg.d_model, cfg.norm_eps)
        self.q = nn.Linear(cfg.d_model, cfg.d_model)
        self.k = nn.Linear(cfg.d_model, kv_dim)
        self.v = nn.Linear(cfg.d_model, kv_dim)
        self.o = nn.Linear(cfg.d_model, cfg.d_model, bias=False)
        self.norm2 = RMSNorm(cfg.d_model, cfg.norm_eps)
        self.mlp = SwiGLU(cfg.d_model, cfg.mlp_hidden)

    def forward(self, x, cos, sin, allowed):
        h = self.norm1(x)
        q = apply_rope(split_heads(self.q(h), self.n_heads), cos, sin)
        k = apply_rope(split_heads(self.k(h), self.n_kv_heads), cos, sin)
        v = split_heads(self.v(h), self.n_kv_heads)
        x = x + self.o(merge_heads(attention(q, k, v, allowed)))
        return x + self.mlp(self.norm2(x)), (k, v)


class KitDecoder(nn.Module):
    def __init__(self, cfg: VLMConfig):
        super().__init__()
        self.cfg = cfg
        self.embed_tokens = nn.Embedding(cfg.vocab_size, cfg.d_model)
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.n_layers))
        self.norm = RMSNorm(cfg.d_model, cfg.norm_eps)

    def embed(self, ids):
        return self.embed_tokens(ids)

    def forward(self, x, mask, causal: bool = True):
        """x [B, T, D] embeddings, mask [B, T] -> (hidden [B, T, D], [(k, v)] per layer). causal=False: every
        token sees every real token (a prefix-LM over the whole input)."""
        t = x.shape[1]
        cos, sin = rope_tables(torch.arange(t, device=x.device), self.cfg.head_dim, self.cfg.rope_base)
        order = torch.ones(t, t, dtype=torch.bool, device=x.device)
        allowed = ((order.tril() if causal else order)[None] & mask[:, None, :])[:, None]  # [B, 1, T, T]
        kv = []
        for layer in self.layers:
            x, layer_kv = layer(x, cos, sin, allowed)
            kv.append(layer_kv)
        return self.norm(x), kv

    def logits(self, hidden):
        return hidden @ self.embed_tokens.weight.t()  # tied, as Qwen2.5-0.5B


class HFDecoder(nn.Module):
    """A randomly initialised Hugging Face causal LM (offline: built from a config, nothing downloads)."""

    def __init__(self, cfg: VLMConfig):
        super().__init__()
        transformers = _transformers()
        options = cfg.hf_config_dict()
        model_type = options.pop("model_type")
        config_class = _hf_config_class(model_type)
        defaults = config_class()
        for key in HF_SPECIAL_IDS:   # e.g. phi3's default pad id 32000, in a kit vocabulary of a few hundred
            value = options.get(key, getattr(defaults, key, None))
            if isinstance(value, int) and not 0 <= value < cfg.vocab_size:
                if key in cfg.hf_config:
                    raise ValueError(f"hf_config {key}={value} lies outside the vocabulary; expected an id in "
                                     f"0..{cfg.vocab_size - 1} (VLMConfig.vocab_size) or None")
                options[key] = None
        self.model = transformers.AutoModelForCausalLM.from_config(config_class(**options))
        self.n_kv_heads, self.head_dim = self._probe(model_type, cfg.d_model)

    @property
    def kv_dim(self) -> int:
        return self.n_kv_heads * self.head_dim

    @torch.no_grad()
    def _probe(self, model_type: str, width: int) -> tuple[int, int]:
        """(kv heads, head dim) as the cache holds them, from one tiny forward (its own generator: the global
        RNG stream is left as it was); a model without a cache, or whose first position sees a later one, is
        refused as not causal."""
        not_causal = (f"hf_config model_type={model_type!r} is not a causal LM; expected a decoder-only type "
                      "such as qwen2, llama, mistral, gpt2 or opt")
        x = torch.randn(1, 3, width, generator=torch.Generator().manual_seed(0))
        changed = x.clone()
        changed[:, -1] += 1.0
        training = self.model.training
        self.model.eval()
        try:
            a, kv = self(x, torch.ones(1, 3, dtype=torch.bool))
            b, _ = self(changed, torch.ones(1, 3, dtype=torch.bool))
        except TypeError:   # no cache to unpack
            raise ValueError(not_causal) from None
        finally:
            self.model.train(training)
        if not kv or not torch.allclose(a[:, :2], b[:, :2]):
            raise ValueError(not_causal)
        return kv[0][0].shape[1], kv[0][0].shape[3]

    def embed(self, ids):
        return self.model.get_input_embeddings()(ids)

    def forward(self, x, mask, causal: bool = True):
        if not causal:
            raise ValueError("a Hugging Face causal LM runs causally only (VLMConfig.prefix_attention needs the kit "
                             "decoder)")
        out = self.model.base_model(inputs_embeds=x, attention_mask=mask.long(), use_cache=True)
        cache = out["cache"] if "cache" in out else out.get("past_key_values")   # renamed in transformers 5
        return out.last_hidden_state, self._cache_layers(cache)

    @staticmethod
    def _cache_layers(cache):
        # The cache's layout moved between transformers releases; all hold post-RoPE [B, kv_heads, T, hd].
        if cache is None:
            raise TypeError("the model returned no key/value cache")
        if hasattr(cache, "layers"):
            return [(layer.keys, layer.values) for layer in cache.layers]
        if hasattr(cache, "key_cache"):
            return list(zip(cache.key_cache, cache.value_cache))
        return [(k, v) for k, v in cache]

    def logits(self, hidden):
        return self.model.get_output_embeddings()(hidden)


class VLM(nn.Module):
    def __init__(self, cfg: VLMConfig):
        super().__init__()
        self.cfg = cfg = cfg.resolved().validate()
        if cfg.patches:
            self.vit = ViTEncoder(cfg)
            self.conv = ConvEncoder(cfg)
            # Prismatic's fused projector: concatenated encoder channels -> GELU MLP -> decoder width.
            self.projector = nn.Sequential(nn.Linear(cfg.vit_dim + cfg.conv_dim, cfg.d_model), nn.GELU(),
                                           nn.Linear(cfg.d_model, cfg.d_model))
        # Where things are, as a plain pixel policy sees it: each keypoint map's expected (y, x) at half the
        # image's resolution, all of them one token (the patch tokens place things only to their 16 px patch).
        if cfg.keypoints:
            self.keypoint_encoder = KeypointEncoder(cfg.keypoints)
            self.keypoint_projector = nn.Sequential(nn.Linear(2 * cfg.keypoints, cfg.d_model), nn.GELU(),
                                                    nn.Linear(cfg.d_model, cfg.d_model))
        # Which of the N images (view x history step) a token came from; RoPE alone only orders them.
        self.image_embed = nn.Parameter(torch.randn(cfg.max_images, cfg.d_model) * 0.02)
        self.decoder = KitDecoder(cfg) if cfg.decoder == "kit" else HFDecoder(cfg)
        if cfg.decoder == "kit":
            for m in self.decoder.modules():  # Qwen2's init: N(0, 0.02), zero biases
                if isinstance(m, (nn.Linear, nn.Embedding)):
                    nn.init.normal_(m.weight, std=0.02)
                if isinstance(m, nn.Linear) and m.bias is not None:
                    nn.init.zeros_(m.bias)

    @property
    def kv_dim(self) -> int:
        """Width of one layer's merged keys (values): the HF decoder's as its cache holds them."""
        return self.decoder.kv_dim if self.cfg.decoder == "hf" else self.cfg.n_kv_heads * self.cfg.head_dim

    def encode_images(self, images):
        """images [B, N, 3, H, W] in [0, 1] -> ([B, N * tokens_per_image, d_model], keypoints [B, N, 2K] or None)."""
        b, n = images.shape[:2]
        frames = images.flatten(0, 1)
        tokens = []
        if self.cfg.patches:
            x = (frames - 0.5) / 0.25
            tokens.append(self.projector(torch.cat([self.vit(x), self.conv(x)], dim=-1)))
        keypoints = None
        if self.cfg.keypoints:   # the keypoint token after each image's patch tokens
            keypoints = self.keypoint_encoder(frames)
            tokens.append(self.keypoint_projector(keypoints)[:, None])
            keypoints = keypoints.view(b, n, -1)
        tokens = torch.cat(tokens, dim=1)
        tokens = tokens.view(b, n, self.cfg.tokens_per_image, self.cfg.d_model)
        return (tokens + self.image_embed[:n, None]).flatten(1, 2), keypoints

    def forward(self, images, text_ids, text_mask, causal: bool | None = None) -> VLMOutput:
        """causal: None follows VLMConfig.prefix_attention; True for a caption the model learns to write."""
        self._check_inputs(images, text_ids, text_mask)
        image_tokens, keypoints = self.encode_images(images)
        text = self.decoder.embed(text_ids)
        x = torch.cat([text[:, :1], image_tokens, text[:, 1:]], dim=1)
        image_mask = torch.ones(image_tokens.shape[:2], dtype=torch.bool, device=text_mask.device)
        mask = torch.cat([text_mask[:, :1], image_mask, text_mask[:, 1:]], dim=1)
        hidden, kv = self.decoder(x, mask, causal=not self.cfg.prefix_attention if causal is None else causal)
        return VLMOutput(kv=kv, mask=mask, hidden=hidden, image_tokens=image_tokens.shape[1], keypoints=keypoints)

    def lm_logits(self, hidden):
        return self.decoder.logits(hidden)

    def vocabulary_keys(self) -> list[str]:
        """State-dict keys of the tensors indexed by token id (embedding, an untied LM head)."""
        if self.cfg.decoder == "kit":
            return ["decoder.embed_tokens.weight"]
        hf = self.decoder.model
        tables = {id(hf.get_input_embeddings().weight), id(hf.get_output_embeddings().weight)}
        return [name for name, p in self.named_parameters(remove_duplicate=False) if id(p) in tables]

    def _check_inputs(self, images, text_ids, text_mask):
        c = self.cfg
        expected = f"float images [B, N, 3, {c.image_size}, {c.image_size}] in [0, 1] with N <= {c.max_images}"
        if images.dim() != 5 or tuple(images.shape[2:]) != (3, c.image_size, c.image_size) \
                or images.shape[1] > c.max_images or not images.is_floating_point():
            raise ValueError(f"VLM images: expected {expected}, got {images.dtype} {tuple(images.shape)}")
        if text_ids.dim() != 2 or text_ids.shape[0] != images.shape[0] or text_ids.shape[1] < 1:
            raise ValueError(f"VLM text_ids: expected long [B={images.shape[0]}, L>=1] starting with BOS, "
                             f"got {tuple(text_ids.shape)}")
        if text_mask.shape != text_ids.shape or text_mask.dtype != torch.bool:
            raise ValueError(f"VLM text_mask: expected bool {tuple(text_ids.shape)} like text_ids, "
                             f"got {text_mask.dtype} {tuple(text_mask.shape)}")
        if text_ids.min() < 0 or text_ids.max() >= c.vocab_size:
            raise ValueError(f"VLM text_ids: ids must lie in 0..{c.vocab_size - 1} (VLMConfig.vocab_size; "
                             f"set it to tokenizer.vocab_size), got {text_ids.min().item()}..{text_ids.max().item()}")


def vlm_contexts(out: VLMOutput) -> list:
    """VLMOutput -> contexts_per_layer, what every head reads: layer l -> [(k_l, v_l, mask)]."""
    return [[(k, v, out.mask)] for k, v in out.kv]


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def param_table(vocab_size: int = 1024, sizes=SIZES) -> list[tuple[str, str, int]]:
    """(size, part, params) rows for the backbone parts, built on the meta device (no memory, instant).

    Parts: vision_vit, vision_conv, projector (with the per-image embeddings), decoder (with the tied
    token embedding), total.
    """
    rows = []
    for size in sizes:
        with torch.device("meta"):
            vlm = VLM(VLMConfig.for_size(size, vocab_size=vocab_size))
        rows += [(size, "vision_vit", count_parameters(vlm.vit)), (size, "vision_conv", count_parameters(vlm.conv)),
                 (size, "projector", count_parameters(vlm.projector) + vlm.image_embed.numel()),
                 (size, "decoder", count_parameters(vlm.decoder))]
        rows.append((size, "total", count_parameters(vlm)))
    return rows


def save_vlm(vlm: VLM, path, **extra) -> None:
    """Atomically write {"config", "state_dict", **extra} (temp file in the same folder, then os.replace)."""
    atomic_write(path, lambda f: torch.save({"config": vlm.cfg.to_dict(), "state_dict": vlm.state_dict(), **extra}, f))


def load_vlm(path, map_location="cpu") -> tuple[VLM, dict]:
    """-> (VLM with the saved weights, the whole saved dict)."""
    saved = torch.load(path, map_location=map_location, weights_only=True)
    if not isinstance(saved, dict) or "config" not in saved or "state_dict" not in saved:
        raise ValueError(f"{path}: not a VLM file written by save_vlm (expected keys 'config' and 'state_dict')")
    vlm = VLM(VLMConfig.from_dict(saved["config"]))
    vlm.load_state_dict(saved["state_dict"])
    return vlm, saved
