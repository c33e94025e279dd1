"""The ``hwp`` command line: the dispatcher (:mod:`experiments.cli.main`) and shared options."""

from experiments.cli.main import COMMAND_MODULES, HwpArgumentParser, build_parser, main

__all__ = ["COMMAND_MODULES", "HwpArgumentParser", "build_parser", "main"]
