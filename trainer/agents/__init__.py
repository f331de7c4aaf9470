"""The skill agents' networks: the skill-conditioned actor-critic, the CIC discriminator, the
DADS skill dynamics, and rolling a skill policy out in an env (``rollout``).

Owns the networks' shapes and forward passes; no training loop (``trainer.pretrain``), no
matching (``trainer.epic``).

May import: trainer.common, trainer.envs.
"""
