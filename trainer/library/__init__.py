"""The skill-library artifact: its format (manifest, safetensors, checksums, loading:
``format``), its bounded file readers (``files``), the strict checks before anything trusts an
artifact (``check``), and the EPIC sampling a library recommends (``sampling``).

Knows no metric, method or search: what selection adds to the checks is
``trainer.selection.servable``.

May import: trainer.common, trainer.agents, trainer.envs, trainer.epic, trainer.models.
"""
