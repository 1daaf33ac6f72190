"""Recovery rollouts as a semi-MDP over recovery decisions (paper, Sec. Recovery Policy and Runtime Switching).

The batched env runs every environment in lock step under the switch of Eq. dugm-switching-rule; only the
steps where the recovery policy is in control are *decisions*. One recovery transition runs from a decision
to the next decision of the same environment, or to the end of its episode:

    o_k --a_k (recovery)--> [nominal continuation: 0 or more steps of the frozen nominal policy] --> o_k'

* its reward is the recovery reward of the decision step (risk reduction, clearance, forward, regularization,
  Eqs. recovery-risk-reward ... recovery-regularization), plus the episode's outcome (Eq.
  recovery-terminal-reward) and the handoff penalty (Eq. recovery-handoff-reward) when the episode ends
  during the nominal continuation: "the corresponding task outcome and handoff signal are assigned to the
  immediately preceding recovery transition";
* its next state o_k' is the observation at the next decision (a new trigger), or the episode's final
  observation; nominal transitions never enter the buffer.

This is what the issue's suggested wrapper (one recovery step = the recovery action plus the frozen nominal
policy run internally until the next trigger or the end of the episode) computes, without its drawback: a
wrapper step has a different length in every environment, which a lock-step batched simulator cannot run.
Here the simulator keeps stepping all B environments each control step, and :class:`TransitionAssembler`
keeps one open transition per environment and closes it when its successor state is known. A transition
still open when a batch is handed to PPO waits for the next batch (it is not cut), so every transition in a
batch has its true successor; the last one of each environment in a batch is bootstrapped from V(o_k').
Discounting is per decision (gamma once per transition), as in the wrapper formulation.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.value.functional import generalized_advantage_estimate

from dugmr import rewards
from dugmr.control.switching import switch_rule
from dugmr.rewards import RECOVERY_TERMS, RecoveryRewardConfig

OBS_KEY = "observation"
_TERM_INDEX = {name: i for i, name in enumerate(RECOVERY_TERMS)}


class TransitionAssembler:
    """Builds recovery transitions from lock-step control steps, one open transition per environment.

    Call :meth:`step` once per control step with the whole batch; :meth:`pop` returns the transitions closed
    so far, sorted by environment and decision time, as a TensorDict ``[N]`` with ``observation``, ``action``,
    ``<log_prob_key>``, ``terms`` [N, len(RECOVERY_TERMS)], ``env``, ``t``, ``continuation`` (nominal steps
    between the decision and its successor), ``handoff_end`` (the episode ended during the nominal
    continuation) and ``next``: ``observation``, ``reward`` [N, 1], ``done`` and ``terminated`` [N, 1].
    """

    def __init__(
        self, batch: int, log_prob_key: str = "action_log_prob", reward_cfg: RecoveryRewardConfig | None = None
    ) -> None:
        self.batch = int(batch)
        self.log_prob_key = log_prob_key
        self.reward_cfg = reward_cfg or RecoveryRewardConfig()  # the outcome and handoff terms
        self.open = torch.zeros(self.batch, dtype=torch.bool)
        self.pending: TensorDictBase | None = None
        self.closed: list[TensorDictBase] = []

    @property
    def ready(self) -> int:
        """Closed transitions waiting in :meth:`pop`."""
        return sum(int(td.batch_size[0]) for td in self.closed)

    def reset(self) -> None:
        """Drop open and closed transitions (a fresh env)."""
        self.open.zero_()
        self.pending = None
        self.closed = []

    def step(
        self,
        obs: TensorDictBase,
        recovery: torch.Tensor,
        action: torch.Tensor,
        log_prob: torch.Tensor,
        terms: Mapping[str, torch.Tensor],
        next_obs: TensorDictBase,
        done: torch.Tensor,
        success: torch.Tensor,
        collision: torch.Tensor,
        timeout: torch.Tensor,
        t: int,
    ) -> None:
        """One control step of all B environments.

        Args:
            obs: the step's observations ``[B]`` (a TensorDict holding ``observation``).
            recovery: [B] bool, the recovery policy was in control (a decision).
            action, log_prob: the executed action [B, 2] and its log-probability [B] (used where ``recovery``).
            terms: the decision step's own reward terms (``risk``, ``clearance``, ``forward``, ``reg``), [B] each.
            next_obs: the observations after the step ``[B]`` (the final one where ``done``).
            done, success, collision, timeout: [B] bool flags of the step's end.
            t: the control-step counter (orders the decisions of an environment).
        """
        b = self.batch
        recovery, done = recovery.reshape(b), done.reshape(b)
        success, collision, timeout = success.reshape(b), collision.reshape(b), timeout.reshape(b)
        # 1. A decision closes the environment's open transition: its successor state is this observation.
        close = self.open & recovery
        if bool(close.any()):
            self._close(close, obs, torch.zeros(b, dtype=torch.bool), torch.zeros(b, dtype=torch.bool))
        # Nominal continuation of the open transitions (before this step's decisions open new ones)
        if self.pending is not None:
            self.pending["continuation"] += (self.open & ~recovery).long()
        # 2. The decision opens a transition with this step's own reward terms.
        if bool(recovery.any()):
            row = torch.zeros(b, len(RECOVERY_TERMS))
            for name, value in terms.items():
                row[:, _TERM_INDEX[name]] = value.reshape(b).float()
            new = TensorDict(
                {
                    OBS_KEY: obs.get(OBS_KEY),
                    "action": action.reshape(b, -1).float(),
                    self.log_prob_key: log_prob.reshape(b).float(),
                    "terms": row,
                    "env": torch.arange(b),
                    "t": torch.full((b,), int(t), dtype=torch.long),
                    "continuation": torch.zeros(b, dtype=torch.long),
                },
                batch_size=[b],
            )
            if self.pending is None:
                self.pending = new.clone()
            self.pending[recovery] = new[recovery]
            self.open |= recovery
        # 3. An episode end credits its outcome (and, after a handoff, the handoff signal) to the open transition.
        ended = done & self.open
        if bool(ended.any()):
            assert self.pending is not None
            handoff_failed = ended & ~recovery & (collision | timeout)
            terms_t = self.pending.get("terms")
            for name, value in self._outcome_terms(success, collision, timeout, handoff_failed).items():
                terms_t[:, _TERM_INDEX[name]] += torch.where(ended, value, torch.zeros_like(value))
            self.pending.set("terms", terms_t)
            self._close(
                ended, next_obs, torch.ones(b, dtype=torch.bool), success | collision, handoff=ended & ~recovery
            )
            self.open &= ~ended

    def _outcome_terms(
        self, success: torch.Tensor, collision: torch.Tensor, timeout: torch.Tensor, handoff_failed: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        out = rewards.recovery_terminal(success, collision, timeout, self.reward_cfg)
        out["handoff"] = rewards.recovery_handoff(handoff_failed, self.reward_cfg)
        return out

    def _close(
        self,
        mask: torch.Tensor,
        next_obs: TensorDictBase,
        done: torch.Tensor,
        terminated: torch.Tensor,
        handoff: torch.Tensor | None = None,
    ) -> None:
        assert self.pending is not None
        sel = self.pending[mask].clone()
        n = int(mask.sum())
        terms = sel.get("terms")
        sel.set("handoff_end", (handoff[mask] if handoff is not None else torch.zeros(n, dtype=torch.bool)))
        sel.set(
            "next",
            TensorDict(
                {
                    OBS_KEY: next_obs.get(OBS_KEY)[mask],
                    "reward": terms.sum(-1, keepdim=True),
                    "done": done[mask].reshape(n, 1),
                    "terminated": terminated[mask].reshape(n, 1),
                },
                batch_size=[n],
            ),
        )
        self.closed.append(sel)

    def pop(self) -> TensorDictBase | None:
        """The closed transitions ``[N]`` sorted by (env, t), or ``None`` when there are none."""
        if not self.closed:
            return None
        out: TensorDictBase = torch.cat(self.closed, 0)  # type: ignore[call-overload]  # TensorDict's cat
        self.closed = []
        key = out.get("env") * (int(out.get("t").max()) + 1) + out.get("t")
        return out[torch.argsort(key)]


@torch.no_grad()
def semi_mdp_advantage(
    batch: TensorDictBase, critic: TensorDictModuleBase, gamma: float, lmbda: float, value_key: str = "state_value"
) -> TensorDictBase:
    """GAE over the (env, t)-sorted transitions of :meth:`TransitionAssembler.pop`, one discount per decision.

    The recursion stops at episode ends and at the last transition of each environment in the batch (its
    successor is still open: bootstrapped from V(o')); a terminal success or collision has no bootstrap.
    Writes ``state_value``, ``advantage`` and ``value_target`` (and ``("next", "state_value")``).
    """
    n = int(batch.batch_size[0])
    value = critic(batch.select(*critic.in_keys)).get(value_key)
    next_value = critic(batch.get("next").select(*critic.in_keys)).get(value_key)
    env = batch.get("env")
    last = torch.ones(n, dtype=torch.bool)
    last[:-1] = env[1:] != env[:-1]
    done = batch.get(("next", "done")).reshape(n) | last
    terminated = batch.get(("next", "terminated")).reshape(n)
    adv, target = generalized_advantage_estimate(
        gamma,
        lmbda,
        value.reshape(1, n, 1),
        next_value.reshape(1, n, 1),
        batch.get(("next", "reward")).reshape(1, n, 1),
        done.reshape(1, n, 1),
        terminated.reshape(1, n, 1),
    )
    batch.set(value_key, value)
    batch.set(("next", value_key), next_value)
    batch.set("advantage", adv.reshape(n, 1))
    batch.set("value_target", target.reshape(n, 1))
    return batch


class RecoveryCollector:
    """Steps the batched env under the switch (frozen nominal actor, frozen RVF, stochastic recovery actor) and
    returns recovery transitions (:class:`TransitionAssembler`) with collection statistics.

    The env keeps running across calls (open transitions wait for the next batch).
    """

    def __init__(
        self,
        env: EnvBase,
        nominal: TensorDictModuleBase,
        recovery: TensorDictModuleBase,
        rvf: TensorDictModuleBase,
        eps_on: float,
        eps_return: float,
        reward_cfg: RecoveryRewardConfig | None = None,
        log_prob_key: str = "action_log_prob",
    ) -> None:
        self.env, self.nominal, self.recovery, self.rvf = env, nominal, recovery, rvf
        self.eps_on, self.eps_return = float(eps_on), float(eps_return)
        self.reward_cfg = reward_cfg or RecoveryRewardConfig()
        self.log_prob_key = log_prob_key
        self.b = int(env.batch_size[0])
        self.assembler = TransitionAssembler(self.b, log_prob_key, self.reward_cfg)
        self.td: TensorDictBase | None = None
        self.t = 0

    def score(self, td: TensorDictBase) -> torch.Tensor:
        out = self.rvf(td.select(*self.rvf.in_keys).clone(False))
        return torch.sigmoid(out.get("rvf_logit").reshape(-1).float())

    def _start(self) -> None:
        self.td = self.env.reset()
        self.root_score = self.score(self.td)
        self.mode = torch.zeros(self.b, dtype=torch.bool)
        self.prev_action = torch.zeros(self.b, 2)
        self.assembler.reset()

    @torch.no_grad()
    def collect(self, min_transitions: int, max_env_steps: int = 5_000_000) -> tuple[TensorDictBase, dict[str, Any]]:
        """Step until at least ``min_transitions`` recovery transitions are closed; return them and statistics.

        After ``max_env_steps`` environment steps the batch is returned short (``stats["starved"]``).

        Raises:
            RuntimeError: ``max_env_steps`` environment steps passed without a single closed decision (the RVF
                score never reaches ``eps_on``: wrong thresholds for this RVF?).
        """
        if self.td is None:
            self._start()
        assert self.td is not None
        cfg = self.reward_cfg
        stats: dict[str, Any] = {
            "steps": 0,
            "recovery_steps": 0,
            "activations": 0,
            "episodes": 0,
            "success": 0,
            "collision": 0,
            "timeout": 0,
            "handoff_ends": 0,
            "handoff_failures": 0,
            "starved": False,
        }
        while self.assembler.ready < int(min_transitions):
            if stats["steps"] >= max_env_steps and self.assembler.ready > 0:
                stats["starved"] = True  # a short batch rather than none (logged by the stage)
                break
            if stats["steps"] >= max_env_steps:
                raise RuntimeError(
                    f"recovery: {stats['steps']:,} env steps gave {self.assembler.ready} recovery transitions "
                    f"(< {min_transitions}): the RVF score rarely reaches eps_on={self.eps_on:.4f}; "
                    "check thresholds.json"
                )
            td = self.td
            score = self.root_score
            mode = switch_rule(score, self.mode, self.eps_on, self.eps_return)
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                action = self.nominal(td.select(*self.nominal.in_keys).clone(False)).get("action").float()
            log_prob = torch.zeros(self.b)
            if bool(mode.any()):
                with set_exploration_type(ExplorationType.RANDOM):
                    rec = self.recovery(td.select(*self.recovery.in_keys)[mode].clone(False))
                action = action.clone()
                action[mode] = rec.get("action").float()
                log_prob[mode] = rec.get(self.log_prob_key).reshape(-1).float()
            td.set("action", action)
            stepped, root = self.env.step_and_maybe_reset(td)
            nxt = stepped.get("next")
            done = nxt.get("done").reshape(-1)
            next_score = self.score(nxt)
            clearance = nxt.get("clearance").reshape(-1).float()
            v = nxt.get("odom")[:, 3].float()
            terms = {
                "risk": rewards.recovery_risk(score, next_score, cfg),
                "clearance": rewards.recovery_clearance(clearance, cfg),
                "forward": rewards.recovery_forward(clearance, v, cfg),
                "reg": rewards.recovery_regularization(action, self.prev_action, cfg),
            }
            success, collision, timeout = (nxt.get(k).reshape(-1) for k in ("success", "collision", "timeout"))
            before = self.assembler.open.clone()
            self.assembler.step(td, mode, action, log_prob, terms, nxt, done, success, collision, timeout, t=self.t)
            # statistics
            stats["steps"] += self.b
            stats["recovery_steps"] += int(mode.sum())
            stats["activations"] += int((mode & ~self.mode).sum())
            stats["episodes"] += int(done.sum())
            for name, flag in (("success", success), ("collision", collision), ("timeout", timeout)):
                stats[name] += int((done & flag).sum())
            handoff = done & before & ~mode  # the episode ended during a nominal continuation
            stats["handoff_ends"] += int(handoff.sum())
            stats["handoff_failures"] += int((handoff & (collision | timeout)).sum())
            # next step: reset environments start under the nominal policy with a zero previous action
            self.mode = mode & ~done
            self.prev_action = torch.where(done[:, None], torch.zeros_like(action), action)
            new_score = next_score.clone()
            if bool(done.any()):
                new_score[done] = self.score(root[done])
            self.root_score = new_score
            self.td = root
            self.t += 1
        batch = self.assembler.pop()
        assert batch is not None
        return batch, stats
