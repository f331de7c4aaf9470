"""Jobs that turn a config into an artifact: pretraining a library (``train_library``: config
-> pretrain -> artifact) and fitting a dynamics model for an existing one (``fit_model``).

May import: trainer.common, trainer.agents, trainer.envs, trainer.epic, trainer.models,
trainer.library, trainer.selection, trainer.pretrain, trainer.spec.
"""
