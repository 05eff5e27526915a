"""Training: the one trainer loop and what feeds it.

    trainer.py   AdamW, schedule, EMA, checkpoints and exact resume, DDP, the training step
    build.py     the model and dataset of a run, configs resolved from the data (`build_run`)
    pretrain.py  the VLM's caption pretraining stage, cached per size (the paper's LLaVA stage)
    cli.py       `python -m vlaos_core train`

May import: spec, sim, data, model.
"""
