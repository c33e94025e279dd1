"""``hwp drive``: people (and the virtual participant) drive the scenarios in real time.

Modules: :mod:`.devices` (wheel, gamepad, keyboard, virtual participant; TOML axis maps in
``maps/``), :mod:`.session` (the fixed-timestep loop), :mod:`.window` (window and headless
runs), :mod:`.command` (the command). The view is :mod:`hwp_env.driver_view`.
"""

from experiments.studies.drive.command import register

__all__ = ["register"]
