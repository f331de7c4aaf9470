"""The library's learned model of the world: the dynamics ensemble (``dynamics``) and imagined
rollouts and returns of a skill inside it, or inside DADS's skill dynamics (``imagine``).

Fitting a model to a library is a pipeline (``trainer.pipelines.fit_model``); the metrics that
score skills by imagined return are selection's (``trainer.selection.imagined_metric``).

May import: trainer.common, trainer.agents, trainer.envs.
"""
