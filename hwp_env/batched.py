"""N copies of an hwp scenario stepped together in numpy: the world on arrays.

:class:`BatchedScenario` is the :class:`~hwp_env.world.World` with ``ARRAY_OPS``: the same
code as the single env's world (on Python floats), evaluated on ``(n,)`` arrays, so copy
``k`` seeded like ``gymnasium.make(...).reset(seed=...)`` and given the same actions
reproduces it bit for bit (``tests/hwp_env/test_batched.py``). This module adds what only a
batch has: the ``(n, 2)`` action array, the info of one copy as a dict. No Gymnasium here:
the SB3 ``VecEnv`` and the Gymnasium ``VectorEnv`` around it are in :mod:`hwp_env.vector`.
Design: ``docs/batched.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hwp_env.config import ScenarioConfig
from hwp_env.dynamics import ARRAY_OPS
from hwp_env.errors import ConfigError
from hwp_env.scenario import FOLLOWING_DRIVING, Scenario
from hwp_env.world import World

__all__ = ["BatchedScenario"]

_all = np.logical_and.reduce  # ndarray.all without its wrapper


class BatchedScenario(World):
    """The state and dynamics of ``len(rngs)`` copies of one scenario.

    Args:
        config: the scenario configuration (shared by every copy).
        rngs: one generator per copy; copy ``k`` draws from ``rngs[k]`` exactly what a
            single env with that ``np_random`` draws. Replace ``rngs[k]`` to reseed a copy.
        scenario: which scenario (:data:`hwp_env.scenario.SCENARIOS`).
    """

    def __init__(self, config: ScenarioConfig, rngs: list[np.random.Generator],
                 scenario: Scenario = FOLLOWING_DRIVING) -> None:
        if config.observation is not None:
            raise ConfigError("the batched simulator returns the hwp observation vector only; drop the config "
                              "key 'observation' (highway-env observations need gymnasium.make)")
        super().__init__(config, scenario, rngs, ARRAY_OPS)

    def step(self, actions: np.ndarray, rows: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One action per copy: ``(obs, reward, terminated, truncated)``, no auto-reset.

        Args:
            actions: ``(n, 2)`` in [-1, 1] (clipped), as the single env's action.
            rows: a bool mask of the copies that move (default: all); the others keep their
                vehicles, traffic and frame (a copy whose episode ended inside a held action).
        """
        act = np.asarray(actions, dtype=np.float64).reshape(self.n, 2)
        if not _all(np.isfinite(act), axis=None):
            raise ValueError("actions must be finite")
        u = np.minimum(np.maximum(act, -1.0), 1.0)
        return self.step_controls(u[:, 0], u[:, 1], rows)

    def info_arrays(self) -> dict[str, np.ndarray]:
        """The single env's ``info`` keys (but ``case``) as arrays over the copies (NaN where the env says None)."""
        return self.info_values()

    def info(self, k: int, arrays: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
        """Copy ``k``'s info dict, as the single env's (Python scalars, None, the CaseLabel)."""
        arrays = self.info_values() if arrays is None else arrays
        return self.info_dict({key: values[k].item() for key, values in arrays.items()})
