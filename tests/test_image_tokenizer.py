"""ImageTokenizer: reconstruction quality, coarse-to-fine refinement, BSC re-quantisation, freeze/save/load/cache."""
import numpy as np
import pytest
import torch

from vlaos_core.model.image_tokenizer import ImageTokenizer, ImageTokenizerConfig, frames_to_tensor
from vlaos_core.train import image_tokenizer as it

torch.set_num_threads(1)  # tiny ops on a shared 2-core machine: one thread is fastest
SIZE = 32
CFG = ImageTokenizerConfig(image_size=SIZE, latent=8, bits=16, scales=(1, 2, 4, 8), channels=16, batch_size=16)


def tabletop_like_frames(n, seed):
    """A flat background with three coloured boxes at random places: blocky, like a rendered tabletop."""
    rng = np.random.default_rng(seed)
    frames = np.empty((n, SIZE, SIZE, 3), np.uint8)
    for i in range(n):
        frames[i] = rng.integers(40, 120, 3)
        for _ in range(3):
            w, h = rng.integers(6, 14, 2)
            x, y = rng.integers(0, SIZE - 14, 2)
            frames[i, y:y + h, x:x + w] = rng.integers(0, 256, 3)
    return frames


@pytest.fixture(scope="module")
def trained():
    return it.train_image_tokenizer(tabletop_like_frames(256, seed=0), CFG, steps=250, seed=0)


def test_reconstructs_held_out_frames_and_finer_scales_help(trained):
    images = frames_to_tensor(tabletop_like_frames(64, seed=1), SIZE)
    recon = trained.decode(trained.encode(images))
    mse = (recon - images).pow(2).mean().item()
    variance = images.var().item()  # the error of predicting the mean colour everywhere
    assert mse < 0.6 * variance, (mse, variance)
    print(f"held-out mse {mse:.4f} (pixel variance {variance:.4f})")
    with torch.no_grad():
        f = trained.features(images)
        _, f_hat, partial = trained.residual_quantize(f)
        errors = [(trained.decode_features(p).clamp(0, 1) - images).pow(2).mean().item() for p in partial]
    assert all(a > b for a, b in zip(errors, errors[1:])), errors
    print("mse after each scale", [round(e, 4) for e in errors])
    torch.testing.assert_close(trained.decode_features(f_hat).clamp(0, 1), recon)


def test_labels_are_bits_per_scale_and_decode_from_labels(trained):
    images = frames_to_tensor(tabletop_like_frames(2, seed=2), SIZE)
    labels = trained.encode(images)
    assert [x.shape for x in labels] == [(2, s * s, 16) for s in CFG.scales]
    assert all(set(x.unique().tolist()) <= {0, 1} for x in labels)
    flipped = [x.clone() for x in labels]
    flipped[0] = 1 - flipped[0]  # a wrong coarsest token changes the whole picture
    assert (trained.decode(flipped) - trained.decode(labels)).abs().mean() > 1e-3


def test_bsc_flips_requantise_later_scales(trained):
    images = frames_to_tensor(tabletop_like_frames(8, seed=3), SIZE)
    with torch.no_grad():
        f = trained.features(images)
        clean, _, _ = trained.residual_quantize(f)
        flip_prob = torch.zeros(8, len(CFG.scales))
        flip_prob[:, 0] = 0.5
        torch.manual_seed(0)
        noisy, _, _ = trained.residual_quantize(f, flip_prob)
    assert torch.equal(noisy[0], clean[0])  # labels are the unflipped quantisation
    # Later labels are re-quantised from the corrupted reconstruction's residual.
    changed = [(a != b).float().mean().item() for a, b in zip(noisy[1:], clean[1:])]
    assert changed[0] > 0.05, changed


def test_frozen_save_load_gives_identical_outputs(trained, tmp_path):
    assert trained.frozen and not trained.training
    assert all(not p.requires_grad for p in trained.parameters())
    trained.train()
    assert not trained.training  # frozen: stays in eval mode
    path = str(tmp_path / "tok.pt")
    trained.save(path)
    loaded = ImageTokenizer.load(path)
    images = frames_to_tensor(tabletop_like_frames(4, seed=4), SIZE)
    assert loaded.frozen
    torch.testing.assert_close(loaded.decode(loaded.encode(images)), trained.decode(trained.encode(images)),
                               rtol=0, atol=0)
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not an image tokenizer"):
        ImageTokenizer.load(str(tmp_path / "other.pt"))


def test_freezing_keeps_the_features_and_encodes_channels_last(trained):
    unfrozen = ImageTokenizer(CFG)
    unfrozen.load_state_dict(trained.state_dict())
    images = frames_to_tensor(tabletop_like_frames(4, seed=5), SIZE)
    with torch.no_grad():
        plain = unfrozen.eval().features(images)
    assert trained.encoder[0].weight.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(trained.features(images), plain, rtol=0, atol=1e-5)


def test_cache_trains_once_per_input(tmp_path, monkeypatch):
    calls = []
    real_train = it.train_image_tokenizer

    def counting_train(*args, **kwargs):
        calls.append(args[3] if len(args) > 3 else kwargs.get("seed"))
        return real_train(*args, **kwargs)

    monkeypatch.setattr(it, "train_image_tokenizer", counting_train)
    frames = tabletop_like_frames(16, seed=5)
    path = str(tmp_path / "cache" / "tok.pt")
    first = it.cached_image_tokenizer(path, frames, CFG, steps=2, seed=0)
    again = it.cached_image_tokenizer(path, frames, CFG, steps=2, seed=0)
    assert len(calls) == 1 and again.frozen
    for a, b in zip(first.state_dict().values(), again.state_dict().values()):
        assert torch.equal(a, b)
    it.cached_image_tokenizer(path, frames[::-1].copy(), CFG, steps=2, seed=0)  # other frames: retrain
    assert len(calls) == 2


def test_bad_config_and_frames_name_the_problem():
    with pytest.raises(ValueError, match="power of two"):
        ImageTokenizerConfig(image_size=48, latent=8)
    with pytest.raises(ValueError, match="scales"):
        ImageTokenizerConfig(image_size=64, latent=8, scales=(1, 4, 2, 8))
    with pytest.raises(ValueError, match="uint8"):
        frames_to_tensor(np.zeros((2, SIZE, SIZE, 3), np.float32), SIZE)
    with pytest.raises(ValueError, match="images have shape"):
        ImageTokenizer(CFG).features(torch.rand(1, 3, 16, 16))
