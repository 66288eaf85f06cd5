"""Subcommand groups of the ``gesturelets`` CLI; each module has ``register(subparsers)``."""
