"""A trained run's folder, read back: the model with its evaluated weights, tokenizer, norm stats and configs.

    run = load_run("runs/quick/runs/<config hash>")     # or a `python -m vlaos_core train --out` folder
    policy = run.policy()                               # closed loop, as the harness evaluates it
    dataset = run.dataset()                             # its training samples (loaded on demand)

A run folder holds checkpoint.pt (checkpoint.prev.pt while the latest is written), config.json (the resolved
model and data configs, the data files) and tokenizer.json. The IF image tokenizer's frozen weights are part
of the checkpoint's state, so an untrained tokenizer of the run's config is built and filled in.
"""
import json
from dataclasses import dataclass
from pathlib import Path

import torch

from vlaos_core import paths
from vlaos_core.data.dataset import DatasetConfig, DemoDataset, NormStats
from vlaos_core.evaluate.policy import Policy
from vlaos_core.model.diffusion_policy import DiffusionPolicy, DPConfig
from vlaos_core.model.image_tokenizer import ImageTokenizer, ImageTokenizerConfig
from vlaos_core.model.reference import ReferenceConfig, ReferencePolicy
from vlaos_core.model.tokenizer import Tokenizer
from vlaos_core.model.vla import HierarchicalVLA, VLAConfig, build_vla
from vlaos_core.spec import REFERENCES, ConfigError, plans_of_kind
from vlaos_core.train.trainer import CHECKPOINT, PREVIOUS_CHECKPOINT, load_weights


@dataclass
class TrainedRun:
    """A run folder's trained model in eval mode, with what it needs to act and to read its data."""
    folder: Path
    model: torch.nn.Module
    tokenizer: Tokenizer
    stats: NormStats
    model_cfg: VLAConfig | DPConfig | ReferenceConfig
    data_cfg: DatasetConfig
    data_files: list[str]
    step: int                # training steps behind the checkpoint

    def policy(self) -> Policy:
        return Policy(self.model, self.tokenizer, self.stats, views=self.data_cfg.views,
                      action_key=self.data_cfg.action_key)

    def dataset(self) -> DemoDataset:
        """The run's training samples, normalised with its own stats (loaded on the first call, then kept: at
        quick a long-suite dataset holds a few hundred MB of frames)."""
        if not hasattr(self, "_dataset"):
            self._dataset = DemoDataset(self.data_files, self.data_cfg, self.tokenizer, stats=self.stats)
        return self._dataset

    @property
    def planner(self):
        """The part that plans: H's high-level model, otherwise the model itself."""
        return self.model.high if isinstance(self.model, HierarchicalVLA) else self.model


class RunFolderMissing(paths.PathError):
    """A record's run folder is not in this runs folder (a redraw from committed records has none): what needs
    the trained model cannot be shown; the record's numbers still are."""


def run_folder(runs_dir, record) -> Path:
    """Where the runner trained a record's model: <runs_dir>/<profile>/runs/<config hash of what it trained>."""
    return Path(runs_dir) / record.profile / "runs" / record.spec.training_spec().config_hash()


def load_run(folder) -> TrainedRun:
    """The trained run in `folder`, with the checkpoint's evaluated weights (its EMA when it kept one; the
    previous checkpoint when the latest cannot be read, as train.load_checkpoint does)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise paths.PathError(f"{folder} is not a folder; expected a run folder (checkpoint.pt, config.json, "
                              "tokenizer.json) as `python -m vlaos_core train --out` or the harness writes")
    missing = [name for name in ("config.json", "tokenizer.json") if not (folder / name).is_file()]
    if not any((folder / name).is_file() for name in (CHECKPOINT, PREVIOUS_CHECKPOINT)):
        missing.insert(0, CHECKPOINT)
    if missing:
        raise paths.PathError(f"{folder} is not a run folder: it has no {', '.join(missing)}; expected the folder "
                              "`python -m vlaos_core train --out` (or the harness, runs/<profile>/runs/<config hash>) "
                              "writes")
    config = json.loads((folder / "config.json").read_text(encoding="utf-8"))
    if not isinstance(config, dict) or not {"model", "data", "data_files"} <= config.keys():
        raise ConfigError(f"{folder / 'config.json'} lacks the 'model', 'data' and 'data_files' entries; expected "
                          "the trainer's config.json")
    tokenizer = Tokenizer.load(folder / "tokenizer.json")
    paradigm = config["model"].get("paradigm")
    if paradigm == "DP":   # the baseline saves its own config, not a VLAConfig
        model_cfg = DPConfig(**config["model"])
        model = DiffusionPolicy(model_cfg, tokenizer)
    elif paradigm in REFERENCES:   # so does a reference policy
        model_cfg = ReferenceConfig.from_dict(config["model"])
        model = ReferencePolicy(model_cfg, tokenizer)
    else:
        model_cfg = VLAConfig.from_dict(config["model"])
        image_tokenizer = (ImageTokenizer(ImageTokenizerConfig(image_size=model_cfg.image_size)).freeze()
                           if plans_of_kind(model_cfg.plans, "image") else None)
        model = build_vla(model_cfg, tokenizer, image_tokenizer)
    try:
        ckpt = load_weights(model, folder / CHECKPOINT)
    except RuntimeError as error:   # load_state_dict: missing, unexpected or misshapen weights
        raise ConfigError(f"{folder / CHECKPOINT} does not hold the model its config.json describes "
                          f"({str(error).splitlines()[0]}); expected the checkpoint of that run") from None
    # the data files where the run folder says they are, relative to it (older folders: absolute data_files)
    data = [str(folder / p) for p in config["data_paths"]] if config.get("data_paths") else list(config["data_files"])
    return TrainedRun(folder, model.eval(), tokenizer, NormStats.from_dict(ckpt["norm_stats"]), model_cfg,
                      DatasetConfig.from_dict(config["data"]), data, int(ckpt["step"]))
