"""The subcommands of the ``lanekeep`` CLI (see :mod:`studies.cli`)."""
