"""Recovery training: the semi-MDP of recovery decisions (credit assignment across nominal continuations)."""

from dugmr.recovery.rollout import RecoveryCollector, TransitionAssembler, semi_mdp_advantage

__all__ = ["RecoveryCollector", "TransitionAssembler", "semi_mdp_advantage"]
