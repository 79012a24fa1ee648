"""The ``graphpose`` command line: one module per command, assembled in :mod:`graphpose.app.cli.main`."""
