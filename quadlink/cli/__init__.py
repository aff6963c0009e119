"""The ``quadlink`` command line: one module per subcommand (see ``quadlink.cli.main``)."""
