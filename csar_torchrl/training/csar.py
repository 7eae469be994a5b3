"""The CSAR iteration (Liu et al., ICRA 2023, Algorithm 1) over M robots.

One iteration, for M agents (N simulated UR5s and one real UR5), each with its own suction net
psi_m, target net psi_m^-, replay and optimizer state:

1. every agent chooses a suction pixel on its robot's current heightmaps (epsilon-greedy);
2. every robot executes its pick (sim envs optionally in worker threads while the real arm moves);
3. every agent stores its transition and back-propagates its TD loss on the newest transition
   plus a replay sample:
   Gamma_m = grad_psi Huber(Q(psi_m; s, a), r + gamma max_a' Q(psi_m^-; s', a'));
4. consensus over the graph Laplacian L (W = I - L):
   CTA (the paper):  psi_{t+1} = (W kron I) psi_t - alpha Gamma_t  (mix between backward and step)
   ATC (diffusion):  psi_{t+1} = (W kron I)(psi_t - alpha Gamma_t) (mix after the step);
5. target-network updates (after the mix, in both orders) and epsilon annealing.

The same loop runs every strategy of the paper: one sim agent (``sim_only`` pre-training), the
real agent alone (``sim_to_real``), N sim + 1 real with a mixer (``sim_and_real``), or one agent
acting in several envs (``shared_replay``: one net, sim and real transitions in one replay).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from csar_torchrl.consensus import ConsensusHook, MixSchedule

__all__ = ["CSARLoop", "derive_seed"]


def derive_seed(seed: int, *keys: int) -> int:
    """A 31-bit seed derived from ``seed`` and integer keys (robot index, step).

    Examples:
        >>> derive_seed(0, 1, 50) == derive_seed(0, 1, 50) != derive_seed(0, 2, 50)
        True
    """
    return int(np.random.SeedSequence([int(seed), *map(int, keys)]).generate_state(1)[0] >> 1)


class CSARLoop:
    """M robots, their agents and an optional consensus mixer; :meth:`step` is Algorithm 1.

    Args:
        agents: the learning agents (``PixelDQNAgent`` or anything with ``act``, ``add``,
            ``backward``, ``optimizer_step``, ``state_dict``, ``load_state_dict``, ``net``).

    Keyword Args:
        envs: one TorchRL env per robot.
        names: one name per robot (``"sim0"``, ..., ``"real"``); used by metrics and logs.
        agent_of_env: index into ``agents`` of the agent driving each env (default: env ``i`` is
            driven by agent ``i``). ``shared_replay`` drives a sim and the real env with agent 0.
        mixer: a ``ConsensusMixer`` over ``[a.net for a in agents]`` (``None``: no consensus).
        order: ``"cta"`` (combine-then-adapt, the paper) or ``"atc"`` (adapt-then-combine).
        mix_every: mix at iterations 0, k, 2k, ... (``ConsensusHook``'s ``every``, one
            definition: :class:`~csar_torchrl.consensus.MixSchedule`). Both are checked by the
            loop's :class:`~csar_torchrl.consensus.ConsensusHook`, which (with the mixer's
            count of mixes) holds the mixing schedule's state; :meth:`state_dict` saves it.
        parallel_envs: step the envs in a thread pool (one thread per env).
        env_factories: one ``seed -> env`` callable per robot; with them
            ``reset(..., rebuild=True)`` rebuilds the envs from a derived seed (for envs whose
            ``set_seed`` does not re-seed every random source).
        recover_from: exception types (e.g. ``HardwareError`` of a robot fault during a pick or
            a scene reset) after which the robot's env is rebuilt (``env_factories``, a seed
            derived from the iteration: replayable) and the pick retried, up to
            ``max_recoveries`` times in a row; ``()`` lets every error propagate.
        max_recoveries: rebuild-and-retry attempts per pick before the error propagates.

    Examples:
        >>> # agents = [PixelDQNAgent(...) for _ in range(4)]; envs = [SimUR5Env(...)] * 3 + [real]
        >>> # loop = CSARLoop(agents, envs=envs, names=["sim0", "sim1", "sim2", "real"],
        >>> #                 mixer=ConsensusMixer([a.net for a in agents], topo), order="cta")
        >>> # loop.reset(seed=0); out = loop.step(); out["real"]["success"]
    """

    def __init__(
        self,
        agents: Sequence[Any],
        *,
        envs: Sequence[Any],
        names: Sequence[str],
        agent_of_env: Sequence[int] | None = None,
        mixer: Any | None = None,
        order: str = "cta",
        mix_every: int = 1,
        parallel_envs: bool = False,
        env_factories: Sequence[Any] | None = None,
        recover_from: tuple[type[BaseException], ...] = (),
        max_recoveries: int = 3,
    ) -> None:
        if len(envs) != len(names):
            raise ValueError(f"got {len(envs)} envs but {len(names)} names; give one name per env.")
        if len(set(names)) != len(names):
            raise ValueError(f"robot names must be unique, got {list(names)}.")
        agent_of_env = list(range(len(envs))) if agent_of_env is None else list(agent_of_env)
        if len(agent_of_env) != len(envs) or not all(0 <= a < len(agents) for a in agent_of_env):
            raise ValueError(
                f"agent_of_env={agent_of_env} must give, for each of the {len(envs)} envs, an "
                f"index into the {len(agents)} agents."
            )
        if env_factories is not None and len(env_factories) != len(envs):
            raise ValueError(f"got {len(env_factories)} env_factories for {len(envs)} envs.")
        self.agents = list(agents)
        self.envs = list(envs)
        self.env_factories = None if env_factories is None else list(env_factories)
        if recover_from and env_factories is None:
            raise ValueError("recover_from needs env_factories to rebuild a faulted env.")
        self.recover_from = tuple(recover_from)
        self.max_recoveries = int(max_recoveries)
        self.num_recoveries = 0
        self._seed = 0
        self.names = list(names)
        self.agent_of_env = agent_of_env
        self.mixer = mixer
        # the one definition of "when to mix" (iterations 0, k, 2k, ...) and of the CTA / ATC
        # call points, the one owner (with the mixer) of the mixing counters; it also refuses
        # a CTA mix on stale gradients. Without a mixer, order and every are still checked.
        self.consensus_hook = (None if mixer is None
                               else ConsensusHook(mixer, order=order, every=mix_every))
        if mixer is None:
            MixSchedule(mix_every)
            ConsensusHook.check_order(order)
        self.iteration = 0
        self._obs: list[TensorDictBase | None] = [None] * len(self.envs)
        self._pool = ThreadPoolExecutor(len(self.envs)) if parallel_envs and len(envs) > 1 else None

    # ------------------------------------------------------------------ envs
    def reset(self, seed: int, *, key: int = 0, rebuild: bool = False) -> None:
        """Seed and reset every env deterministically from ``(seed, robot index, key)``.

        The training loop calls this at step 0 and at every checkpoint boundary (``key`` = the
        step), so that a resumed run sees exactly the envs an uninterrupted run sees: PyBullet
        states cannot be saved, but a seeded reset can be replayed. ``rebuild`` first re-creates
        each env with ``env_factories[i](seed_i)``.
        """
        if rebuild and self.env_factories is None:
            raise ValueError("reset(rebuild=True) needs env_factories; pass them to CSARLoop.")
        self._seed = int(seed)
        for i in range(len(self.envs)):
            s = derive_seed(seed, i, key)
            if rebuild:
                self.envs[i].close()
                self.envs[i] = self.env_factories[i](s)
            self.envs[i].set_seed(s)
            self._obs[i] = self.envs[i].reset()

    def _execute(self, i: int, td: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        action = td.get("action").clone()
        for attempt in range(self.max_recoveries + 1):
            try:
                return self.envs[i].step_and_maybe_reset(td)
            except self.recover_from as err:
                if attempt == self.max_recoveries:
                    raise
                # the robot faulted (e.g. a scene reset found no free spot): restart its cell
                # from a seed derived from the iteration (replayable) and retry the same pick
                warnings.warn(f"{self.names[i]}: {type(err).__name__}: {err}; rebuilding its env "
                              f"and retrying the pick (attempt {attempt + 1}).", stacklevel=2)
                self.num_recoveries += 1
                try:
                    self.envs[i].close()
                except Exception:  # a faulted env may not close cleanly
                    pass
                s = derive_seed(self._seed, i, self.iteration, 1_000_003 + attempt)
                self.envs[i] = self.env_factories[i](s)
                self.envs[i].set_seed(s)
                obs = self.envs[i].reset()
                td = td.empty().update(obs.exclude("action", "next"))
                td.set("action", action)
        raise AssertionError("unreachable")

    # ------------------------------------------------------------ Algorithm 1
    def step(self) -> dict[str, dict[str, float]]:
        """One CSAR iteration; returns per-robot ``success``, ``reward``, ``loss``, ``epsilon``."""
        if any(o is None for o in self._obs):
            raise RuntimeError("call loop.reset(seed) before loop.step().")
        # 1. every agent chooses a pixel on its robot's heightmaps
        with torch.no_grad():
            tds = [
                self.agents[a].act(self._obs[i], explore=True)
                for i, a in enumerate(self.agent_of_env)
            ]
        # 2. every robot executes its pick (simultaneously when parallel_envs)
        if self._pool is not None:
            results = list(self._pool.map(self._execute, range(len(self.envs)), tds))
        else:
            results = [self._execute(i, td) for i, td in enumerate(tds)]
        # 3. store transitions; TD loss on newest + replay, gradients Gamma_t at psi_t
        for (transition, _), a in zip(results, self.agent_of_env, strict=True):
            self.agents[a].add(transition)
        infos = [agent.backward() or {} for agent in self.agents]
        # 4. consensus + 5. optimizer step (targets, epsilon); "when" is the hook's MixSchedule
        hook = self.consensus_hook
        mix = hook is not None and hook.will_mix
        if hook is not None:
            hook.before_step()  # CTA: psi <- W psi; the step then applies -alpha Gamma_t
        # with ATC the target update waits for the mix, so targets copy psi_{t+1} in both orders
        late_target = mix and hook.order == "atc"
        for agent in self.agents:
            if late_target:
                agent.optimizer_step(update_target=False)
            else:
                agent.optimizer_step()
        if hook is not None:
            hook.after_step()  # ATC: psi <- W (psi - alpha Gamma_t)
        if late_target:
            for agent in self.agents:
                agent.update_target()
        self.iteration += 1
        out = {}
        pairs = zip(results, self.agent_of_env, strict=True)
        for i, ((transition, next_obs), a) in enumerate(pairs):
            self._obs[i] = next_obs
            nxt = transition.get("next")
            loss = infos[a].get("loss", float("nan"))
            out[self.names[i]] = {
                "success": float(nxt.get("suction_success").float().reshape(-1)[0]),
                "reward": float(nxt.get("reward").reshape(-1)[0]),
                "loss": float(loss.detach()) if torch.is_tensor(loss) else float(loss),
                "epsilon": float(self.agents[a].epsilon),
            }
        return out

    @property
    def num_mixes(self) -> int:
        """Consensus mixes so far (the mixer's count; 0 without a mixer)."""
        return 0 if self.consensus_hook is None else self.consensus_hook.num_mixes

    # ----------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        """Agents (nets, targets, optimizers, epsilon, counters), loop counters and the mixing
        schedule (the hook's iterations and the mixer's mixes: ``"consensus"``).

        Replays are saved separately (``agent.dump_replay``); env states are replayed by
        :meth:`reset` at the checkpoint step.
        """
        return {
            "iteration": self.iteration,
            "num_recoveries": self.num_recoveries,
            "agents": [agent.state_dict() for agent in self.agents],
            "consensus": {} if self.consensus_hook is None else self.consensus_hook.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        if len(state["agents"]) != len(self.agents):
            raise ValueError(
                f"checkpoint holds {len(state['agents'])} agents, this run has "
                f"{len(self.agents)}; resume with the same strategy and num_sim."
            )
        for agent, sd in zip(self.agents, state["agents"], strict=True):
            agent.load_state_dict(sd)
        self.iteration = int(state["iteration"])
        if self.consensus_hook is not None:  # the mix and topology schedules resume in phase
            if "consensus" not in state:
                raise ValueError(
                    "checkpoint has no 'consensus' state (written by a csar_torchrl before the "
                    "mixing schedule was saved with the loop); start a new run_dir.")
            self.consensus_hook.load_state_dict(state["consensus"])
        self.num_recoveries = int(state.get("num_recoveries", 0))

    def close(self) -> None:
        """Stops the worker threads and closes the envs."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        for env in self.envs:
            if not getattr(env, "is_closed", False):
                env.close()
