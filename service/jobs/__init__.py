"""Jobs (docs/architecture.md): a table-backed queue with leases, and the trainer worker.

- ``models``: the ``jobs`` and ``job_events`` tables.
- ``params``: the parameters of each job kind (validated, with limits); ``schemas``: the
  table of kinds, the ``POST /jobs`` body made from it, and the read models.
- ``queue``: every state change of a job, each one transaction: submit, claim, heartbeat,
  finish, release, reap, cancel; worker writes are fenced by the lease token.
- ``reads``: one job, its read model, the list; ``events``: a job's log lines and metrics
  (appended with the state changes, listed for the API).
- ``runner``: runs one claimed job body with a heartbeat thread; ``kinds``: the bodies.
- ``worker``: the claim loop (``skillmatch worker`` and the in-process worker of ``serve``).
"""
