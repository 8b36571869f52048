"""The ``impulsive-gym`` command line: one module per subcommand."""
