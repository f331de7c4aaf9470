"""The pieces of the remote CLI, :mod:`skillmatch_client.cli`: what every command shares
(:mod:`.common`), the ``jobs`` commands (:mod:`.jobs`), the ``libraries`` commands
(:mod:`.libraries`)."""
