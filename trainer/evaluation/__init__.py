"""Measuring skills on real envs: the zero-shot harness (IRM against the env-sample baselines,
``harness``), long-horizon sequences (``long_horizon``, ``seq_tasks``), the HRL baseline
(``hrl``), finetuning (``finetune``) and the dev / held-out goal sets (``goals``).

May import: trainer.common, trainer.agents, trainer.envs, trainer.epic, trainer.models,
trainer.library, trainer.selection, trainer.spec, trainer.pretrain.
"""
