"""The ``predict`` protocol of stable-baselines3 for policies with per-env state.

:class:`PerEnvPolicy` is the one implementation of that protocol for the pilot, the
human-driver model and trained RL agents: it accepts one observation or a batch
``(n_envs, n_obs)``, keeps one state object per env (created by ``_new_state``), starts a
fresh state where ``episode_start`` is true, and calls ``_act_batch(batch, states)``
(by default ``_act(obs, state)`` per env). A subclass whose law also exists on arrays sets
``_array_min_envs`` and defines ``_new_array_state(n)``, ``_reset_array_rows(state, rows)``
and ``_act_arrays(batch, state)``: batches of at least that many envs then take one state
object for all of them and one numpy pass (the same actions, faster on many copies).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hwp_env.observation import OBSERVATION_FIELDS

__all__ = ["PerEnvPolicy"]

_N_OBS = len(OBSERVATION_FIELDS)


class PerEnvPolicy:
    """Mixin: subclasses define ``_new_state()`` and ``_act(obs, state) -> action``."""

    _states: list[Any]
    #: Batches of at least this many envs act through ``_act_arrays`` (``None``: never).
    _array_min_envs: int | None = None
    _array_state: Any = None
    _array_state_n: int = 0

    def _new_state(self) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def _new_array_state(self, n: int) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def _reset_array_rows(self, state: Any, rows: np.ndarray) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _act_arrays(self, batch: np.ndarray, state: Any) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _act(self, obs: np.ndarray, state: Any) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _act_batch(self, batch: np.ndarray, states: list[Any]) -> np.ndarray:
        """Actions ``(n_envs, 2)`` for a batch; override to act on the whole batch at once."""
        return np.stack([self._act(obs, state) for obs, state in zip(batch, states)])

    def reset(self) -> None:
        """Forget all per-episode state (a new state is made at the next ``predict``)."""
        self._states = []
        self._array_state = None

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
        if self._array_min_envs is not None and n >= self._array_min_envs:
            self._states = []
            if self._array_state is None or self._array_state_n != n:
                self._array_state, self._array_state_n = self._new_array_state(n), n
            elif starts is not None and starts.size:
                self._reset_array_rows(self._array_state, starts)
            return self._act_arrays(batch, self._array_state), None
        self._array_state = None
        if len(self._states) != n:
            self._states = [self._new_state() for _ in range(n)]
        elif starts is not None:
            for i in starts:
                self._states[i] = self._new_state()
        actions = self._act_batch(batch, self._states)
        return (actions[0] if single else actions), None
