"""What one training run trains: the model and the dataset built from demo files, configs resolved from the data.

`build_run` is shared by `python -m vlaos_core train` (train/cli.py) and the experiment runner: the model
config decides chunk, history, image size and plans, the dataset config the views and demos, the demo files
the action and proprio dimensions, the annotations the loc grid; the IF image tokenizer and the
caption-pretrained VLM are trained once and cached.
"""
import json
from dataclasses import dataclass, replace
from pathlib import Path

import torch
import torch.distributed as dist

from vlaos_core.data.dataset import DemoDataset, text_corpus
from vlaos_core.model.image_tokenizer import ImageTokenizerConfig
from vlaos_core.model.reference import build_reference
from vlaos_core.model.tokenizer import Tokenizer
from vlaos_core.model.vla import build_vla
from vlaos_core.spec import PARADIGM_PARTS, REFERENCES, REPRESENTATIONS, ConfigError, plans_of_kind
from vlaos_core.train.config import IMAGE_TOKENIZER_STEPS
from vlaos_core.train.image_tokenizer import cached_image_tokenizer
from vlaos_core.train.pretrain import init_from_pretrained


@dataclass
class BuiltRun:
    """What `build_run` returns: a fresh model, its dataset and the configs as resolved from the data."""
    model: torch.nn.Module
    dataset: object          # DemoDataset
    tokenizer: object        # Tokenizer
    model_cfg: object        # VLAConfig: loc grid, views, action/proprio dimensions and plan budgets filled in
    data_cfg: object         # DatasetConfig: the model's chunk, history, image size and plans


def one_rank_at_a_time(make):
    """make() on rank 0 first, then on each other rank in turn: rank 0 trains and caches what the others then
    load (the IF tokenizer, the pretrained VLM). A plain call outside torchrun."""
    rank, world = (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)
    result = None
    for turn in range(world):
        if turn == rank:
            result = make()
        if world > 1:
            dist.barrier()
    return result


def build_run(data, model_cfg, data_cfg, out_dir, seed: int = 0, lang_max_len: int | None = None,
              visual_max_len: int | None = None, tokenizer=None,
              image_tokenizer_steps: int = IMAGE_TOKENIZER_STEPS,
              image_tokenizer_path=None, vlm_pretrain: dict | None = None) -> BuiltRun:
    """The model and dataset of one training run on demo file(s) `data` (what `python -m vlaos_core train`
    and `experiment.run_spec` both train).

    The model config is the authority on chunk, n_hist, image_size, plans and point_cloud (copied into the
    dataset config; a 3D model's demo files must hold clouds of its point count); the dataset config on views
    (n_views) and which demos; the demo files on action_dim and
    proprio_dim (a LIBERO file's 7-D actions train a 7-D head); the annotations on the loc grid. Plan
    budgets default to the longest label, so a head can emit its own labels. `tokenizer`: reuse one (e.g.
    the tokenizer of the model an H run initialises from), else one is fitted on the data's texts. The IF
    image tokenizer is trained once on the training frames and cached at `image_tokenizer_path` (default
    out_dir/image_tokenizer.pt; runs that pass one path share it while their frames, steps and seed match;
    under torchrun rank 0 trains it, the others then read its cache). Weights are seeded by `seed`,
    identical on every rank and every resume. `vlm_pretrain` = {"source": demo file(s) with annotations,
    "steps": N, "cache_dir": folder}: the VLM (H: the high level's) starts from the caption-pretrained VLM of
    its size (the paper's LLaVA stage, `train/pretrain.py`), trained once and cached. Rank 0 writes
    out_dir/tokenizer.json. Raises ValueError (ConfigError, DatasetError, DemoFormatError) naming the bad field.
    """
    rank = dist.get_rank() if dist.is_initialized() else 0
    texts, loc_grid = text_corpus(data, data_cfg.validate())
    model_cfg = replace(model_cfg, n_views=len(data_cfg.views), loc_grid=loc_grid or model_cfg.loc_grid).validate()
    data_cfg = replace(data_cfg, chunk=model_cfg.chunk, n_hist=model_cfg.n_hist, image_size=model_cfg.image_size,
                       plans=model_cfg.plans, point_cloud=bool(model_cfg.point_cloud),
                       visual_plan_image=PARADIGM_PARTS[model_cfg.paradigm].hierarchical
                       and bool(plans_of_kind(model_cfg.plans, "drawn")),
                       privileged=model_cfg.paradigm == "oracle").validate()
    out_dir = Path(out_dir)
    tokenizer = tokenizer or Tokenizer.fit(texts, loc_grid=model_cfg.loc_grid)
    dataset = DemoDataset(data, data_cfg, tokenizer)
    if model_cfg.point_cloud and dataset.points.shape[1] != model_cfg.point_cloud:
        raise ConfigError(f"the demos' point clouds have {dataset.points.shape[1]} points; the model reads "
                          f"VLAConfig.point_cloud={model_cfg.point_cloud}: expected demos collected with "
                          f"--point-cloud {model_cfg.point_cloud}")
    given = {name: value for name, value in (("lang_max_len", lang_max_len), ("visual_max_len", visual_max_len))
             if value is not None}
    budgets = dict(given)   # each token plan's generation budget: as given, else its longest label
    for plan, (labels, _) in dataset.plan_tokens.items():
        field, longest = REPRESENTATIONS[plan].max_len, labels.shape[1]
        if field in given and given[field] < longest:
            raise ValueError(f"--{field.replace('_', '-')}={given[field]} is shorter than the longest "
                             f"{REPRESENTATIONS[plan].paper_name} label ({longest} tokens with BOS/EOS); "
                             f"expected >= {longest}")
        if field not in given:
            budgets[field] = max(budgets.get(field, 0), longest)
    model_cfg = replace(model_cfg, action_dim=dataset.action_dim, proprio_dim=dataset.proprio_dim,
                        **budgets).validate()
    image_tokenizer = None
    if plans_of_kind(model_cfg.plans, "image"):
        # Trained once on the training frames, then frozen.
        frames = dataset.goal_frames[:: max(1, len(dataset.goal_frames) // 4096)].transpose(0, 2, 3, 1)
        tok_cfg = ImageTokenizerConfig(image_size=dataset.image_size)
        path = str(image_tokenizer_path or out_dir / "image_tokenizer.pt")
        image_tokenizer = one_rank_at_a_time(
            lambda: cached_image_tokenizer(path, frames, tok_cfg, image_tokenizer_steps, seed=seed))
    torch.manual_seed(seed)
    model = (build_reference(model_cfg, tokenizer, dataset) if model_cfg.paradigm in REFERENCES
             else build_vla(model_cfg, tokenizer, image_tokenizer))
    if vlm_pretrain:
        _init_vlm_from_pretrained(model, tokenizer, vlm_pretrain, rank)
    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        _save_tokenizer(out_dir / "tokenizer.json", tokenizer)
    return BuiltRun(model, dataset, tokenizer, model_cfg, data_cfg)


def _save_tokenizer(path: Path, tokenizer) -> None:
    """Write the run's tokenizer; one already there with another vocabulary belongs to another run's
    checkpoint and is refused, not overwritten."""
    if path.exists():
        try:
            same = json.loads(path.read_text(encoding="utf-8")) == tokenizer.to_dict()
        except ValueError:
            same = False
        if not same:
            raise ValueError(f"{path} holds another run's tokenizer (other data or plans); expected this run's: "
                             "use another out_dir (or --overwrite)")
        return
    tokenizer.save(path)


def _init_vlm_from_pretrained(model, tokenizer, settings: dict, rank: int) -> None:
    vlm = getattr(getattr(model, "high", model), "vlm", None)
    if vlm is None:
        raise ConfigError(f"VLAConfig.paradigm={model.cfg.paradigm!r}: has no VLM to initialise from the "
                          "pretrained one; expected one of A, I-I, I-E, H")
    unknown = sorted(set(settings) - {"source", "steps", "cache_dir"})
    if unknown or "source" not in settings:
        raise ValueError(f"vlm_pretrain={settings!r}: expected keys source (demo files), steps, cache_dir")
    one_rank_at_a_time(lambda: init_from_pretrained(vlm, tokenizer, settings["source"], steps=settings.get("steps"),
                                                    cache_dir=settings.get("cache_dir"), progress=rank == 0))


