"""The IF image tokenizer's training stage: reconstruction MSE + commitment on the run's agentview frames, then
frozen; cached by the hash of its frames, config, steps and seed."""
import hashlib
import json
import os

import numpy as np
import torch
import torch.nn.functional as F

from vlaos_core.atomic import atomic_write_text, file_lock
from vlaos_core.model.image_tokenizer import ImageTokenizer, ImageTokenizerConfig, frames_to_tensor
from vlaos_core.train.trainer import fit


def train_image_tokenizer(frames: np.ndarray, cfg: ImageTokenizerConfig, steps: int, seed: int = 0) -> ImageTokenizer:
    """Train on uint8 frames [N, H, W, 3] for `steps` minibatches (AdamW, cosine decay); return it frozen."""
    images = frames_to_tensor(frames, cfg.image_size)
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    tok = ImageTokenizer(cfg)

    def loss_of_step(step):
        batch = images[torch.randint(len(images), (cfg.batch_size,), generator=generator)]
        recon, commit, _ = tok.reconstruct(batch)
        return F.mse_loss(recon, batch) + cfg.commit_weight * commit

    fit(tok, loss_of_step, steps, cfg.lr)
    return tok.freeze()


def cached_image_tokenizer(path: str, frames: np.ndarray, cfg: ImageTokenizerConfig, steps: int,
                           seed: int = 0) -> ImageTokenizer:
    """Load the tokenizer at `path` if it was trained on the same frames, config, steps and seed; else train
    and save it there. The key is stored next to it (`path`.json), so a changed input retrains."""
    key = {"config": cfg.to_dict(), "steps": steps, "seed": seed,
           "frames_sha1": hashlib.sha1(np.ascontiguousarray(frames).tobytes()).hexdigest()}
    key_path = f"{path}.json"
    with file_lock(path):   # the variants of a seed share one tokenizer: parallel workers train it once
        if os.path.exists(path) and os.path.exists(key_path):
            with open(key_path) as fh:
                if json.load(fh) == json.loads(json.dumps(key)):
                    return ImageTokenizer.load(path)
        tok = train_image_tokenizer(frames, cfg, steps, seed)
        tok.save(path)
        atomic_write_text(key_path, json.dumps(key))
    return tok
