"""Reward-free pretraining of skills: the shared TD3 loop and its config (``loop``), the CIC and
DADS objectives (``cic``, ``dads``) and the replay buffer (``replay``).

Writes no artifact (``trainer.pipelines.train_library`` does).

May import: trainer.common, trainer.agents, trainer.envs.
"""
