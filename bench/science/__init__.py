"""Science benches: what skill selection achieves and what its computations cost, in process.

Zero-shot tables on the dev and held-out goal sets of ``trainer.evaluation.goals`` (planar,
Fetch Reach and Push, Franka Kitchen, long-horizon Fetch), waypoint and imagined-return
selection, finetuning an IRM pick against a random skill, Kitchen diagnostics, batched EPIC
against the reference loop, the spec language's evaluation speed, and a Ray pretraining sweep.
"""
