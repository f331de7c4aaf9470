"""Jobs (docs/architecture.md): a table-backed queue with leases, and the trainer worker.

- ``models``: the ``jobs`` and ``job_events`` tables.
- ``schemas``: request bodies per job kind (validated, with limits) and the read models.
- ``queue``: every state change of a job, each one transaction: submit, claim, heartbeat,
  finish, release, reap, cancel; worker writes are fenced by the lease token.
- ``runner``: runs one claimed job body with a heartbeat thread; ``kinds``: the bodies.
- ``worker``: the claim loop (``skillmatch worker`` and the in-process worker of ``serve``).
"""
