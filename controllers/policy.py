"""The ``predict`` protocol of stable-baselines3 for policies with per-env state.

:class:`PerEnvPolicy` is the one implementation of that protocol for the pilot, the
human-driver model and trained RL agents. It accepts one observation or a batch
``(n_envs, n_obs)``; one observation is a batch of one. A subclass acts on the whole batch
over arrays: ``_new_array_state(n)`` makes the state of ``n`` envs, ``_reset_array_rows(state,
rows)`` starts fresh histories where ``episode_start`` is true, and ``_act_arrays(batch,
state)`` returns the ``(n, 2)`` actions. A batch of another size starts fresh.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hwp_env.observation import OBSERVATION_FIELDS

__all__ = ["PerEnvPolicy"]

_N_OBS = len(OBSERVATION_FIELDS)


class PerEnvPolicy:
    """Mixin: subclasses define ``_new_array_state``, ``_reset_array_rows`` and ``_act_arrays``."""

    _array_state: Any = None
    _array_state_n: int = 0

    def _new_array_state(self, n: int) -> Any:  # pragma: no cover - abstract
        """The state of ``n`` envs at the start of their episodes."""
        raise NotImplementedError

    def _reset_array_rows(self, state: Any, rows: np.ndarray) -> None:  # pragma: no cover - abstract
        """Fresh episodes for the envs ``rows`` (indices) of ``state``."""
        raise NotImplementedError

    def _act_arrays(self, batch: np.ndarray, state: Any) -> np.ndarray:  # pragma: no cover - abstract
        """Actions ``(n, 2)`` for the observations ``(n, n_obs)``; updates ``state``."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget all per-episode state (a new state is made at the next ``predict``)."""
        self._array_state = None
        self._array_state_n = 0

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """Action for an observation (or a batch ``(n_envs, n_obs)``), stable-baselines3 style.

        Args:
            observation: one observation or a batch of them.
            state: unused (the policy keeps its per-env history itself); returned as ``None``.
            episode_start: bool or array of bools; ``True`` starts a fresh history for that
                env. Pass it at the first step of every episode (or call :meth:`reset`).
            deterministic: accepted for the protocol; see the subclass.

        Returns:
            ``(action, None)`` with ``action`` of shape ``(2,)`` or ``(n_envs, 2)``.
        """
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs.reshape(1, -1) if single else obs
        if batch.ndim != 2 or batch.shape[1] != _N_OBS:
            raise ValueError(f"observation must have shape ({_N_OBS},) or (n_envs, {_N_OBS}), got {obs.shape}")
        n = batch.shape[0]
        starts = None if episode_start is None else np.flatnonzero(
            np.broadcast_to(np.asarray(episode_start, dtype=bool), (n,)))
        if self._array_state is None or self._array_state_n != n:
            self._array_state, self._array_state_n = self._new_array_state(n), n
        elif starts is not None and starts.size:
            self._reset_array_rows(self._array_state, starts)
        actions = self._act_arrays(batch, self._array_state)
        return (actions[0] if single else actions), None
