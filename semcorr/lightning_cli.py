"""LightningCLI for ``semcorr fit|validate|test``.

The model and data module are typed components configured from YAML (``configs/``) or flags. Each run
writes everything under one run folder (default ``runs/<command>-<timestamp>``, set with ``--run_dir``):
the resolved ``config.yaml``, checkpoints, and the Weights & Biases offline files.
"""

from __future__ import annotations

from typing import Any

from lightning.pytorch.cli import LightningCLI

from semcorr.model.demo_data import DemoDataModule
from semcorr.model.module import CrossPoseModule


class SemcorrLightningCLI(LightningCLI):
    def __init__(self, args: list[str], run_dir: str, **kwargs: Any) -> None:
        self.run_dir = run_dir
        trainer_defaults = {
            "default_root_dir": run_dir,
            "max_epochs": 1,
            "log_every_n_steps": 10,
            "logger": {
                "class_path": "lightning.pytorch.loggers.WandbLogger",
                "init_args": {"offline": True, "save_dir": run_dir, "project": "semcorr"},
            },
        }
        trainer_defaults.update(kwargs.pop("trainer_defaults", {}))
        super().__init__(
            CrossPoseModule,
            DemoDataModule,
            args=args,
            trainer_defaults=trainer_defaults,
            save_config_kwargs={"overwrite": True},
            **kwargs,
        )

    def add_arguments_to_parser(self, parser: Any) -> None:
        parser.link_arguments("data.steps", "trainer.max_steps")
        parser.link_arguments("data.backbone", "model.backbone")
        parser.link_arguments("data.backbone_kwargs", "model.backbone_kwargs")
        parser.link_arguments("data.objects", "model.objects")
        parser.link_arguments("data.feature_dim", "model.feature_dim", apply_on="instantiate")
