"""Skill selection: the metric registry (``metrics``; EPIC's in ``epic_metric``, the model's in
``imagined_metric``), the method registry (``methods``), the searches (``search``, and
``batched_search`` for CEM joined across concurrent requests), a library's matching context and
the selection of skills for a task (``matching``), the default metric (``default_metric``) and
what an artifact needs to be served (``servable``).

May import: trainer.common, trainer.agents, trainer.envs, trainer.epic, trainer.models,
trainer.library, trainer.spec.
"""
