"""Serving machinery that wraps the math from outside: dynamic batching of concurrent
selections (``batching``, installed through ``trainer.common.batch``), the cost estimate of a
selection before it runs (``cost``), and matching contexts stored beside the artifacts
(``context_store``).

Nothing below imports this package: the math sees the runtime only through the seams in
``trainer.common``.

May import: trainer.common, trainer.agents, trainer.envs, trainer.epic, trainer.models,
trainer.library, trainer.selection, trainer.spec.
"""
