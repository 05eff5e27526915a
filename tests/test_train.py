"""The trainer: LR schedule, data order, exact resume (in process and after SIGKILL), refusal of a foreign
checkpoint, atomic checkpoint writes, DDP with two gloo processes == one process, and the CLI.

Most tests train `TinyPolicy`, a small real network (conv + MLP with dropout) on a real DemoDataset, so a
test takes seconds; the CLI test builds the real VLA-OS model through build_vla. This file is also the
worker script the subprocess tests launch (`python tests/test_train.py OUT [options]`, or under torchrun).
"""
import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import torch.nn as nn

from vlaos_core.data.dataset import DatasetConfig, DemoDataset, text_corpus
from vlaos_core.diff import settings_diff
from vlaos_core.model.tokenizer import Tokenizer
from vlaos_core.train import cli as train_cli
from vlaos_core.train import trainer
from vlaos_core.train.trainer import TrainConfig, epoch_order, lr_at, train

sys.path.insert(0, str(Path(__file__).parent))
from test_dataset import write_demo_file  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CHUNK = 4


@dataclass
class TinyPolicyConfig:
    hidden: int = 32
    dropout: float = 0.1
    chunk: int = CHUNK


class TinyPolicy(nn.Module):
    """Conv over the stacked views + proprio -> MLP -> an action chunk; a plain mean L1 loss plus a small
    action-magnitude term (so the output dict carries loss parts, as VLA models' does)."""

    def __init__(self, cfg: TinyPolicyConfig, n_views: int = 2, image_size: int = 16, dims: int = 5):
        super().__init__()
        self.cfg = cfg
        self.conv = nn.Conv2d(3 * n_views, 8, kernel_size=4, stride=4)
        self.mlp = nn.Sequential(nn.Linear(8 * (image_size // 4) ** 2 + dims, cfg.hidden), nn.GELU(),
                                 nn.Dropout(cfg.dropout), nn.Linear(cfg.hidden, cfg.chunk * dims))

    def forward(self, batch):
        images = batch["images"][:, -1].flatten(1, 2)  # current frame, views stacked as channels
        features = torch.cat([self.conv(images).flatten(1), batch["proprio"][:, -1]], dim=1)
        pred = self.mlp(features).view_as(batch["actions"])
        action = (pred - batch["actions"]).abs().mean()
        magnitude = pred.pow(2).mean()
        return {"loss": action + 0.01 * magnitude, "action": action, "magnitude": magnitude}


def make_dataset(data_path) -> DemoDataset:
    texts, grid = text_corpus(data_path)
    return DemoDataset(data_path, DatasetConfig(chunk=CHUNK), Tokenizer.fit(texts, loc_grid=grid or 4))


def make_model(dropout: float = 0.1, hidden: int = 32) -> TinyPolicy:
    torch.manual_seed(1234)
    return TinyPolicy(TinyPolicyConfig(hidden=hidden, dropout=dropout))


def run(data_path, out_dir, dropout=0.1, **overrides):
    """One training invocation as the worker and the in-process tests do it (one thread: bitwise comparable)."""
    torch.set_num_threads(1)
    cfg = TrainConfig(**{"steps": 24, "batch_size": 8, "lr": 3e-3, "min_lr": 1e-4, "warmup_steps": 4,
                         "ema": 0.9, "log_every": 2, "ckpt_every": 6, "out_dir": str(out_dir), "progress": False,
                         **overrides})
    return train(make_model(dropout), make_dataset(data_path), cfg)


def weights(out_dir, key="model") -> dict:
    return torch.load(Path(out_dir) / "checkpoint.pt", weights_only=False)[key]


def assert_same_state(a: dict, b: dict, atol=0.0):
    assert a.keys() == b.keys()
    for k in a:
        same = torch.equal(a[k], b[k]) if atol == 0 else torch.allclose(a[k], b[k], atol=atol, rtol=0)
        assert same, f"{k} differs (max abs diff {(a[k] - b[k]).abs().max().item():.3g})"


def metric_lines(out_dir) -> list[dict]:
    lines = [json.loads(line) for line in (Path(out_dir) / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in line.items() if k != "samples_per_s"} for line in lines]


@pytest.fixture(scope="module")
def data_path(tmp_path_factory):
    return write_demo_file(tmp_path_factory.mktemp("train") / "suite.hdf5", demos_per_task=3, length=12,
                           annotate=False)


@pytest.fixture(scope="module")
def reference(data_path, tmp_path_factory):
    """An uninterrupted 24-step run; resumed runs must end bitwise equal to it."""
    out = tmp_path_factory.mktemp("reference")
    result = run(data_path, out)
    return out, result


def test_lr_schedule_warms_up_linearly_then_follows_a_cosine_to_min_lr():
    cfg = TrainConfig(steps=110, lr=1.0, min_lr=0.1, warmup_steps=10)
    assert [lr_at(s, cfg) for s in (0, 4, 9)] == pytest.approx([0.1, 0.5, 1.0])
    assert lr_at(10, cfg) == pytest.approx(1.0)
    assert lr_at(60, cfg) == pytest.approx(0.55)  # halfway through the cosine: (lr + min_lr) / 2
    assert lr_at(110, cfg) == pytest.approx(0.1)
    lrs = [lr_at(s, cfg) for s in range(10, 110)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))
    assert lr_at(0, TrainConfig(steps=5, warmup_steps=0, lr=2.0, min_lr=0.0)) == pytest.approx(2.0)
    for bad, message in [({"steps": 0}, "steps=0"), ({"min_lr": 1.0, "lr": 0.1}, "min_lr=1.0"),
                         ({"ema": 1.5}, "ema=1.5"), ({"device": "tpu"}, "device='tpu'"),
                         ({"stop_at": 2000}, "stop_at=2000")]:
        with pytest.raises(ValueError, match=f"TrainConfig.{message}"):
            TrainConfig(**bad).validate()


def test_ema_warms_up_then_averages_with_its_decay():
    model = nn.Linear(3, 2)
    ema = trainer.EMA(model, decay=0.99)
    assert [round(ema.decay_at(s), 4) for s in (0, 1, 8, 10_000)] == [0.1, 0.1818, 0.5, 0.99]
    expected = {k: v.clone() for k, v in model.state_dict().items()}
    for step in range(300):
        with torch.no_grad():
            for p in model.parameters():
                p.add_(0.01 * (step % 7 - 3))
        ema.update(model, step)
        d = min(0.99, (1 + step) / (10 + step))
        expected = {k: d * expected[k] + (1 - d) * v for k, v in model.state_dict().items()}
    assert all(torch.allclose(ema.shadow[k], expected[k], atol=1e-6) for k in expected)
    # warmed up, the average forgets the random initial weights: their share after 300 steps is tiny
    share = np.prod([1 - (1 - min(0.99, (1 + s) / (10 + s))) for s in range(300)])
    assert share < 1e-3 < 0.99 ** 300 * 10


def test_epoch_order_is_seeded_and_ranks_partition_the_global_batch():
    one = epoch_order(50, epoch=3, seed=7)
    assert np.array_equal(one, epoch_order(50, epoch=3, seed=7)) and sorted(one) == list(range(50))
    assert not np.array_equal(one, epoch_order(50, epoch=4, seed=7))
    ranks = [epoch_order(50, epoch=3, seed=7, rank=r, world=2) for r in (0, 1)]
    for step in range(50 // 8):  # per-rank batch 4 x 2 ranks == one process with batch 8
        merged = np.concatenate([r[step * 4:(step + 1) * 4] for r in ranks])
        assert sorted(merged) == sorted(one[step * 8:(step + 1) * 8])


def test_outputs_config_metrics_and_result(reference):
    out, result = reference
    assert result.step == 24 and result.start_step == 0 and result.samples_per_s > 0
    lines = metric_lines(out)
    assert [line["step"] for line in lines] == list(range(2, 25, 2))
    assert {"loss", "action", "magnitude", "lr", "epoch"} <= lines[0].keys()
    assert lines[-1]["loss"] < lines[0]["loss"]  # it learns
    config = json.loads((out / "config.json").read_text())
    assert config["train"]["steps"] == 24 and config["model"] == {"hidden": 32, "dropout": 0.1, "chunk": CHUNK}
    assert config["data"]["chunk"] == CHUNK and config["world_size"] == 1
    stats = json.loads((out / "norm_stats.json").read_text())
    assert len(stats["action_low"]) == 5
    ckpt = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ckpt["step"] == 24 and ckpt["norm_stats"] == stats and ckpt["ema"] is not None
    assert not torch.equal(ckpt["ema"]["mlp.0.weight"], ckpt["model"]["mlp.0.weight"])
    model = make_model()
    trainer.load_weights(model, out / "checkpoint.pt", ema=True)
    assert torch.equal(model.state_dict()["mlp.0.weight"], ckpt["ema"]["mlp.0.weight"])


def test_stop_and_resume_in_process_equals_an_uninterrupted_run(data_path, reference, tmp_path):
    ref_out, _ = reference
    first = run(data_path, tmp_path, stop_at=9)  # stops between checkpoints 6 and 12: 9 is checkpointed too
    assert first.step == 9 and torch.load(tmp_path / "checkpoint.pt", weights_only=False)["step"] == 9
    resumed = run(data_path, tmp_path)           # a fresh model and dataset; everything comes from the checkpoint
    assert resumed.start_step == 9 and resumed.step == 24
    for key in ("model", "ema"):
        assert_same_state(weights(tmp_path, key), weights(ref_out, key))
    assert metric_lines(tmp_path) == metric_lines(ref_out)


def test_a_runs_folder_moved_mid_run_with_its_data_resumes(data_path, reference, tmp_path):
    ref_out, _ = reference
    old = tmp_path / "old"
    (old / "data").mkdir(parents=True)
    shutil.copy(data_path, old / "data" / data_path.name)
    run(old / "data" / data_path.name, old / "run", stop_at=9)
    new = tmp_path / "elsewhere" / "runs"
    new.parent.mkdir()
    old.rename(new)   # a user moves (or copies) the whole runs folder
    resumed = run(new / "data" / data_path.name, new / "run")
    assert resumed.start_step == 9 and resumed.step == 24
    assert_same_state(weights(new / "run"), weights(ref_out))
    saved = torch.load(new / "run" / "checkpoint.pt", weights_only=False)["signature"]["data_files"]
    assert saved == [data_path.name]   # no machine's path in a checkpoint


def test_a_checkpoint_from_another_config_refuses_to_load(data_path, tmp_path):
    run(data_path, tmp_path, steps=6, stop_at=2)
    with pytest.raises(ValueError) as error:
        run(data_path, tmp_path, steps=6, lr=1e-3)
    assert "differing fields: train.lr: 0.003 -> 0.001" in str(error.value)
    with pytest.raises(ValueError, match="model.dropout: 0.1 -> 0.0"):
        run(data_path, tmp_path, steps=6, dropout=0.0)
    assert settings_diff({"a": {"b": 1}}, {"a": {"b": 1, "c": 2}}) == ["a.c: '<absent>' -> 2"]
    # A field added later (trainer.ADDED_LATER) at its default is the same as absent, either way round ...
    before, now = {"data": {"shift": 4}}, {"data": {"shift": 4, "point_cloud": False}}
    assert trainer.signature_diff(before, now) == trainer.signature_diff(now, before) == []
    # ... and any other value of it is a difference
    assert trainer.signature_diff(before, {"data": {"shift": 4, "point_cloud": True}}) == \
        ["data.point_cloud: False -> True"]


def test_a_failing_checkpoint_write_leaves_the_previous_checkpoint_intact(data_path, tmp_path, monkeypatch):
    run(data_path, tmp_path, steps=6, stop_at=3)
    before = weights(tmp_path)

    def crash_mid_write(obj, f):
        f.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(trainer.torch, "save", crash_mid_write)
    with pytest.raises(OSError, match="disk full"):
        run(data_path, tmp_path, steps=6)  # trains on, then fails at its next checkpoint (step 6)
    monkeypatch.undo()
    assert_same_state(weights(tmp_path), before)
    assert torch.load(tmp_path / "checkpoint.pt", weights_only=False)["step"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt", "config.json", "metrics.jsonl",
                                                          "norm_stats.json"]  # no temp file left behind


def worker_command(data_path, out_dir, *extra) -> list[str]:
    return [sys.executable, str(Path(__file__).resolve()), str(data_path), str(out_dir), *map(str, extra)]


def worker_env() -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
            "OMP_NUM_THREADS": "1"}


def test_sigkill_mid_run_then_resume_loses_nothing(data_path, reference, tmp_path):
    ref_out, _ = reference
    # --slow sleeps in each forward (not in the maths) so the kill lands mid-run on a busy machine.
    proc = subprocess.Popen(worker_command(data_path, tmp_path, "--slow", 0.15), env=worker_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    ckpt = tmp_path / "checkpoint.pt"
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            metrics = tmp_path / "metrics.jsonl"
            if ckpt.exists() and metrics.exists() and len(metrics.read_text().splitlines()) >= 4:
                break
            time.sleep(0.05)
        assert proc.poll() is None, f"the worker ended before it could be killed: {proc.stdout.read().decode()}"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    killed_at = torch.load(ckpt, weights_only=False)["step"]
    assert 0 < killed_at < 24
    done = subprocess.run(worker_command(data_path, tmp_path), env=worker_env(), capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[-1])["start_step"] == killed_at
    for key in ("model", "ema"):
        assert_same_state(weights(tmp_path, key), weights(ref_out, key))
    assert metric_lines(tmp_path) == metric_lines(ref_out)  # no step lost, none logged twice


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_gloo_processes_match_one_process_on_the_same_global_batch(data_path, tmp_path):
    settings = {"steps": 8, "batch_size": 4, "ema": None, "dropout": 0.0}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(free_port()), *worker_command(data_path, tmp_path / "ddp")[1:],
           *[f"--{k}={v}" for k, v in settings.items()]]
    done = subprocess.run(cmd, env=worker_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    single = run(data_path, tmp_path / "single", steps=8, batch_size=8, ema=None, dropout=0.0)
    assert single.step == 8
    assert json.loads((tmp_path / "ddp" / "config.json").read_text())["world_size"] == 2
    assert_same_state(weights(tmp_path / "ddp"), weights(tmp_path / "single"), atol=1e-6)
    ddp_loss = [line["loss"] for line in metric_lines(tmp_path / "ddp")]
    assert ddp_loss == pytest.approx([line["loss"] for line in metric_lines(tmp_path / "single")], abs=1e-6)


def test_cli_trains_a_real_vla_and_rejects_bad_configs(tmp_path, capsys):
    data = write_demo_file(tmp_path / "annotated.hdf5", length=8)
    tiny_vlm = json.dumps({"n_layers": 1, "d_model": 32, "n_heads": 2, "n_kv_heads": 1, "mlp_hidden": 64,
                           "vit_dim": 32, "vit_layers": 1, "conv_dim": 32})
    common = ["--data", str(data), "--size", "S", "--vlm", tiny_vlm, "--chunk", "2", "--steps", "4",
              "--batch-size", "4", "--warmup-steps", "1", "--log-every", "2", "--no-progress"]
    torch.set_num_threads(1)
    assert train_cli.main([*common, "--out", str(tmp_path / "ie"), "--paradigm", "I-E", "--plan", "L,V"]) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert summary["step"] == 4 and {"lang", "visual", "action"} <= summary["metrics"].keys()
    tokenizer = Tokenizer.load(tmp_path / "ie" / "tokenizer.json")
    assert tokenizer.loc_grid == 4
    config = json.loads((tmp_path / "ie" / "config.json").read_text())
    assert config["model"]["paradigm"] == "I-E" and config["data"]["plans"] == ["L", "V"]
    assert (config["model"]["action_dim"], config["model"]["proprio_dim"]) == (5, 5)   # the kit file's widths
    longest = max(len(tokenizer.encode(text)) for text in text_corpus(data)[0] if text.startswith("TASK"))
    assert config["model"]["lang_max_len"] == longest  # the plan budget defaults to the longest label

    bad = [(["--paradigm", "A", "--plan", "L"], "VLAConfig.plans=('L',)"),
           (["--paradigm", "X"], "VLAConfig.paradigm='X'"),
           (["--paradigm", "I-I", "--plan", "L,Q"], "unknown planning representation(s) ['Q']"),
           (["--image-size", "10"], "VLAConfig.image_size=10: expected a multiple of loc_grid=4"),
           (["--steps", "0"], "TrainConfig.steps=0"),
           (["--steps", "2", "--warmup-steps", "5"], "--warmup-steps 5: expected 0 to --steps (2)"),
           (["--paradigm", "I-I", "--plan", "L", "--lang-max-len", "3"], "--lang-max-len=3 is shorter than")]
    for args, message in bad:
        assert train_cli.main([*common, "--out", str(tmp_path / "bad"), *args]) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "bad" / "checkpoint.pt").exists()
    bare = write_demo_file(tmp_path / "bare.hdf5", length=8, annotate=False)
    assert train_cli.main([*common, "--data", str(bare), "--out", str(tmp_path / "bad"), "--paradigm", "I-I",
                         "--plan", "V"]) == 2
    assert "plan 'V' needs data/demo_0/annotations/visual" in capsys.readouterr().err
    short = [a for a in common if a not in ("--warmup-steps", "1")] + ["--steps", "2"]
    assert train_cli.main([*short, "--out", str(tmp_path / "short")]) == 0   # the default warm-up fits a short run
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["step"] == 2


def test_a_truncated_latest_checkpoint_falls_back_to_the_previous_one(data_path, reference, tmp_path, capsys):
    ref_out, _ = reference
    run(data_path, tmp_path, stop_at=12)              # checkpoints at 6 and 12: 12 is the latest, 6 the previous
    assert torch.load(tmp_path / "checkpoint.prev.pt", weights_only=False)["step"] == 6
    latest = tmp_path / "checkpoint.pt"
    latest.write_bytes(latest.read_bytes()[:1000])    # what a full disk or a bad copy leaves
    capsys.readouterr()
    resumed = run(data_path, tmp_path)
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"warning: checkpoint {latest} is unreadable (") and err.count("\n") == 0
    assert err.endswith(f"resuming from the previous checkpoint {tmp_path / 'checkpoint.prev.pt'}")
    assert resumed.start_step == 6 and resumed.step == 24
    for key in ("model", "ema"):                      # nothing lost: the redone steps are bitwise the same
        assert_same_state(weights(tmp_path, key), weights(ref_out, key))
    assert metric_lines(tmp_path) == metric_lines(ref_out)
    assert torch.load(tmp_path / "checkpoint.prev.pt", weights_only=False)["step"] == 18


def test_a_truncated_checkpoint_without_a_previous_one_is_refused_by_name(data_path, tmp_path):
    run(data_path, tmp_path, steps=6, stop_at=3)
    latest = tmp_path / "checkpoint.pt"
    latest.write_bytes(latest.read_bytes()[:1000])
    truncated = latest.read_bytes()
    with pytest.raises(ValueError, match=f"checkpoint {latest} is unreadable .* and there is no checkpoint.prev.pt "
                                         "to fall back to"):
        run(data_path, tmp_path, steps=6)
    assert latest.read_bytes() == truncated and not (tmp_path / "checkpoint.prev.pt").exists()


def _poisoned_from(step: int, poison):
    """TinyPolicy.forward that applies `poison(self, out)` from training step `step` on."""
    forward, calls = TinyPolicy.forward, []

    def poisoned(self, batch):
        out = forward(self, batch)
        calls.append(None)
        return poison(self, out) if len(calls) > step else out
    return poisoned


@pytest.mark.parametrize("what, poison", [
    ("loss is nan", lambda self, out: {**out, "loss": out["loss"] * float("nan")}),
    # sqrt at 0 has an infinite slope: the loss stays finite, the gradient does not
    ("the gradient norm is nan", lambda self, out: {**out, "loss": out["loss"] + (self.mlp[0].weight * 0).abs()
                                                     .sqrt().sum()}),
])
def test_a_non_finite_loss_or_gradient_stops_training_and_keeps_the_last_good_checkpoint(
        data_path, tmp_path, monkeypatch, what, poison):
    monkeypatch.setattr(TinyPolicy, "forward", _poisoned_from(5, poison))
    with pytest.raises(FloatingPointError, match=f"training diverged: {what}.* at step 5; stopped before the "
                                                 f"optimiser step, the last good checkpoint {tmp_path}/checkpoint.pt "
                                                 "is kept"):
        run(data_path, tmp_path, ckpt_every=2)
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert ckpt["step"] == 4 and all(torch.isfinite(v).all() for v in ckpt["model"].values())


def test_non_finite_norm_stats_are_refused_before_anything_is_written(data_path, tmp_path):
    dataset = make_dataset(data_path)
    dataset.stats.action_low[2] = float("nan")
    cfg = TrainConfig(steps=2, batch_size=8, warmup_steps=1, out_dir=str(tmp_path / "run"), progress=False)
    with pytest.raises(ValueError, match=r"norm stats action_low are not finite at dimension\(s\) \[2\]"):
        train(make_model(), dataset, cfg)
    assert not (tmp_path / "run" / "norm_stats.json").exists() and not (tmp_path / "run" / "checkpoint.pt").exists()


def test_cli_refuses_bad_paths_bad_data_and_another_runs_folder_in_one_line(tmp_path, capsys):
    data = write_demo_file(tmp_path / "annotated.hdf5", length=8)
    tiny_vlm = json.dumps({"n_layers": 1, "d_model": 32, "n_heads": 2, "n_kv_heads": 1, "mlp_hidden": 64,
                           "vit_dim": 32, "vit_layers": 1, "conv_dim": 32})
    common = ["--data", str(data), "--vlm", tiny_vlm, "--chunk", "2", "--steps", "1", "--batch-size", "4",
              "--warmup-steps", "1", "--no-progress"]
    a_file = tmp_path / "a_file"
    a_file.write_text("mine")
    nan_data = tmp_path / "nan.hdf5"
    nan_data.write_bytes(data.read_bytes())
    with h5py.File(nan_data, "r+") as f:
        f["data/demo_1/actions"][3, 0] = np.nan
    out = tmp_path / "out"
    cases = [(["--out", str(a_file)], f"--out {a_file} is a file; expected a folder"),
             (["--out", "/proc/x"], "--out /proc/x: cannot write in /proc"),
             (["--out", str(out), "--data", str(tmp_path)], f"--data {tmp_path} is a folder; expected a file"),
             (["--out", str(out), "--data", str(tmp_path / "absent.hdf5")], "absent.hdf5 does not exist"),
             (["--out", str(out), "--init-from", str(tmp_path)], f"--init-from {tmp_path} is a folder"),
             (["--out", str(out), "--vlm", "{bad json"], "--vlm '{bad json' is not valid JSON"),
             (["--out", str(out), "--vlm", "[1]"], "--vlm '[1]' is a JSON list; expected an object"),
             (["--out", str(out), "--views", "nosuchview"], "--views nosuchview: "),
             (["--out", str(out), "--data", str(nan_data), "--image-size", "16"],
              "demo_1/actions has non-finite values at 1 step(s), the first at step 3")]
    for args, message in cases:
        assert train_cli.main([*common, *args]) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    assert not out.exists() and a_file.read_text() == "mine"

    torch.set_num_threads(1)
    assert train_cli.main([*common, "--out", str(out), "--plan", "none"]) == 0    # --plan none: no planning heads
    assert json.loads((out / "config.json").read_text())["model"]["plans"] == []
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert train_cli.main([*common, "--out", str(out), "--lr", "1e-2"]) == 2       # another run's folder: refused
    assert "differing fields: train.lr: 0.0003 -> 0.01" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    (out / "checkpoint.pt").unlink()            # no checkpoint left, but the config says another run wrote it
    assert train_cli.main([*common, "--out", str(out), "--lr", "1e-2"]) == 2
    assert f"{out / 'config.json'} was written by another run configuration" in capsys.readouterr().err
    assert train_cli.main([*common, "--out", str(out), "--lr", "1e-2", "--overwrite"]) == 0
    assert json.loads((out / "config.json").read_text())["train"]["lr"] == 0.01


def worker(argv: list[str]) -> None:
    """Train TinyPolicy as `run` does; under torchrun, join the gloo group first."""
    p = argparse.ArgumentParser()
    p.add_argument("data")
    p.add_argument("out")
    p.add_argument("--slow", type=float, default=0.0, help="seconds to sleep per forward pass")
    p.add_argument("--steps", type=int, default=24)
    p.add_argument("--batch_size", type=int, default=8)
    p.add_argument("--ema", type=lambda s: None if s == "None" else float(s), default=0.9)
    p.add_argument("--dropout", type=float, default=0.1)
    args = p.parse_args(argv)
    trainer.init_distributed("cpu")
    if args.slow:
        TinyPolicy.forward = _slowed(TinyPolicy.forward, args.slow)
    result = run(args.data, args.out, dropout=args.dropout, steps=args.steps, batch_size=args.batch_size,
                 ema=args.ema)
    if not torch.distributed.is_initialized() or torch.distributed.get_rank() == 0:
        print(json.dumps({"step": result.step, "start_step": result.start_step}))
    if torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def _slowed(forward, seconds):
    def slow_forward(self, batch):
        time.sleep(seconds)
        return forward(self, batch)
    return slow_forward


if __name__ == "__main__":
    worker(sys.argv[1:])


def test_cli_starts_the_vlm_from_the_cached_pretrained_vlm(tmp_path, capsys):
    data = write_demo_file(tmp_path / "annotated.hdf5", length=8)
    tiny_vlm = json.dumps({"n_layers": 1, "d_model": 32, "n_heads": 2, "n_kv_heads": 1, "mlp_hidden": 64,
                           "vit_dim": 32, "vit_layers": 1, "conv_dim": 32})
    common = ["--data", str(data), "--size", "S", "--vlm", tiny_vlm, "--chunk", "2", "--steps", "1",
              "--batch-size", "4", "--warmup-steps", "1", "--no-progress", "--lr", "1e-9", "--min-lr", "0"]
    pretrain = ["--vlm-pretrain", str(data), "--vlm-pretrain-steps", "2",
                "--vlm-pretrain-cache", str(tmp_path / "cache")]
    torch.set_num_threads(1)
    assert train_cli.main([*common, "--out", str(tmp_path / "scratch")]) == 0
    assert train_cli.main([*common, "--out", str(tmp_path / "pre"), *pretrain]) == 0
    assert len(list((tmp_path / "cache").glob("S-*.pt"))) == 1   # pretrained once, cached
    capsys.readouterr()

    def vlm_weights(run):
        state = torch.load(tmp_path / run / "checkpoint.pt", weights_only=False)["model"]
        return {k: v for k, v in state.items() if k.startswith("vlm.")}

    scratch, pre = vlm_weights("scratch"), vlm_weights("pre")
    assert scratch.keys() == pre.keys()
    assert any(not torch.allclose(scratch[k], pre[k]) for k in scratch)   # a 1e-9 step cannot explain it

    assert train_cli.main([*common, "--out", str(tmp_path / "dp"), "--paradigm", "DP", *pretrain]) == 2
    assert "has no VLM to initialise" in capsys.readouterr().err
