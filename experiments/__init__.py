"""Experiment runners and the ``hwp`` command line (cleanrl-style scripts that import the library)."""
