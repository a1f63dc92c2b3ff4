"""The ``piflog`` command: thin wrappers over :mod:`piflog`, one module per subcommand."""
