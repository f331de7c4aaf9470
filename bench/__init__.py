"""Benchmarks, each printing one JSON line of figures (they go to docs/benchmarks.md).

Run from the repository root as modules, ``python -m bench.<group>.<name> [flags]``:

- ``bench.science``: what the method achieves (zero-shot tables, EPIC's cost and agreement).
- ``bench.serving``: what the service costs (latency, throughput, cold starts, pages).
- ``bench.robustness``: what the service withstands (hostile input, fuzzing, killed workers).

Scripts import no other script; what they share is ``bench.support``. The goal sets the science
benches evaluate on belong to the protocol: ``trainer.evaluation.goals``.
"""
