"""Machinery every package may use: the two seams between the science and the runtime.

- ``cancel``: cooperative cancellation checkpoints. A long loop calls ``checkpoint()`` once per
  iteration; it does nothing unless the runtime entered the code under a deadline or a token.
- ``batch``: batchable calls. ``coalesce(key, run_batch, item)`` is ``run_batch([item])[0]``
  unless the runtime installed a batcher (``trainer.runtime.batching.Hub``), which may run it
  with concurrent callers' items.
- ``losses``: the loss protocol between the matching math and the searches (``LossFn``, the
  ``Scorer`` a matcher offers for many tasks' candidates at once).

Nothing here knows about skills, envs or requests.

May import: nothing else from trainer.
"""
