"""The adaptable SAC+GRU navigation policy (Algorithm 1): networks, training, evaluation."""
from policies.policy import DEFAULT_CHECKPOINT, Policy, PolicyLoadError, load_policy

__all__ = ["DEFAULT_CHECKPOINT", "Policy", "PolicyLoadError", "load_policy"]
