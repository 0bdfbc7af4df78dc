"""The ``garmage`` command line: the top layer (core <- models <- stages <- tasks <- flows <- CLI)."""
