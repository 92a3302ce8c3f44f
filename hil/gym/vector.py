"""A vectorised :class:`~hil.gym.env.HilEnv`: B trials of one machine side by side, and their batched rollout.

:class:`HilVectorEnv` steps B environments (each with a plant core of its own) in lockstep,
in this process (Gymnasium's :class:`~gymnasium.vector.SyncVectorEnv`: a per-sample step
needs the observation before the next action, which a pool of worker processes would pay
for with a round trip per sample). :meth:`HilVectorEnv.run_episodes` runs B whole episodes of
given action sequences (open-loop plans, e.g. the candidates of a sampling optimiser or a
learning law's next feedforward) on :class:`hil.loop.batch.BatchedRunner`, on several
cores at once; each is, bit for bit, the episode :class:`HilEnv` gives for the same seed and
actions.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium.vector import SyncVectorEnv

from hil.gym.env import HilEnv

__all__ = ["HilVectorEnv"]


class HilVectorEnv(SyncVectorEnv):
    """``num_envs`` copies of ``HilEnv(machine, scenario, feedback=...)`` (module docstring)."""

    def __init__(self, num_envs: int = 2, machine: str | None = None, scenario: Any = None, *,
                 feedback: bool = True, **kwargs: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1; got num_envs={num_envs!r}")
        self._args = (machine, scenario, feedback)
        super().__init__([lambda: HilEnv(machine, scenario, feedback=feedback) for _ in range(num_envs)], **kwargs)

    def run_episodes(self, actions: Sequence[Any], seeds: Sequence[int], *, workers: int | None = None,
                backend: str = "process") -> list[Any]:
        """Whole episodes of the action sequences ``actions[b]`` (N, n_axes) with seeds ``seeds[b]``, batched.

        Returns the :class:`hil.loop.trial.EmulatorTrial` of each (``last_trial`` of the episode's environment).
        """
        from hil.loop.batch import BatchedRunner, TrialJob
        from hil.loop.controller import ControllerBlock

        env0: HilEnv = self.envs[0]
        if len(actions) != len(seeds):
            raise ValueError(f"actions and seeds must have the same length; got {len(actions)} and {len(seeds)}")
        jobs = []
        for u, s in zip(actions, seeds):
            env = HilEnv(*self._args[:2], feedback=self._args[2]) if jobs else env0
            u = np.asarray(u, dtype=np.float64)
            if u.shape != (env0.N, env0.machine.n_axes):
                raise ValueError(f"actions[b] must have shape {(env0.N, env0.machine.n_axes)}; got {u.shape}")
            ctrl = ControllerBlock(env.ctrl.controller, env.machine, tick=env.ctrl.tick)
            jobs.append(TrialJob(env.port.core, ctrl, env.r, env.r_fine, u, int(s)))
        with BatchedRunner(workers or min(len(jobs), 2), backend=backend) as runner:
            return runner.run(jobs)
