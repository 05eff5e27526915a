"""The registries in spec are the one place a planning representation or a paradigm is declared: a toy
representation added in this file alone trains through the train CLI, and the trained model generates it."""
import json
from dataclasses import replace

import torch
from test_dataset import write_demo_file  # noqa: E402

from vlaos_core.data.dataset import DemoDataset
from vlaos_core.experiment.run_folder import load_run
from vlaos_core.spec import PLANS, REPRESENTATIONS, Representation, parse_plans
from vlaos_core.train import cli as train_cli

# A token plan read from the language annotation, under its own name, head and loss: nothing else declares it.
TOY = Representation("T", "toy", "toy plan", annotation="language", max_len="lang_max_len")
TINY_VLM = json.dumps({"n_layers": 1, "d_model": 32, "n_heads": 2, "n_kv_heads": 1, "mlp_hidden": 64,
                       "vit_dim": 32, "vit_layers": 1, "conv_dim": 32})


def test_a_representation_declared_in_one_entry_trains_through_the_cli_and_is_generated(tmp_path, capsys,
                                                                                      monkeypatch):
    monkeypatch.setitem(REPRESENTATIONS, "T", TOY)
    assert parse_plans("T+L") == ("L", "T") and PLANS == ("L", "V", "IF")   # registry order; the paper's three
    data = write_demo_file(tmp_path / "annotated.hdf5", length=8)
    torch.set_num_threads(1)
    out = tmp_path / "toy"
    assert train_cli.main(["--data", str(data), "--size", "S", "--vlm", TINY_VLM, "--chunk", "2", "--steps", "4",
                           "--batch-size", "4", "--warmup-steps", "1", "--log-every", "2", "--no-progress",
                           "--out", str(out), "--paradigm", "I-E", "--plan", "T,V"]) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert summary["step"] == 4 and {"toy", "visual", "action"} <= summary["metrics"].keys()
    run = load_run(out)
    assert run.model_cfg.plans == ("V", "T") and list(run.model.heads) == ["V", "T"]
    dataset = run.dataset()
    batch = dataset.get_batch([0, 1], shifts=torch.zeros(2, len(run.data_cfg.views), 2, dtype=torch.int64))
    plans = run.model.generate_plans(run.model.encode(batch))
    assert plans["T"][0].shape[0] == 2 and plans["T"][1][:, 0].all()   # the toy head generates, BOS first
    language = DemoDataset(run.data_files, replace(run.data_cfg, plans=("L",)), run.tokenizer, stats=run.stats)
    assert torch.equal(batch["toy_ids"], language.get_batch([0, 1])["lang_ids"])   # its target: its annotation
