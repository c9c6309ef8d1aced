"""Behaviour policies: random, scripted experts for Push and Slide, and loaded checkpoints.

A policy is any object with `act(obs, rng) -> float32 (4,)` in [-1, 1] and `reset()` between
episodes; `obs` is the env's dict (`observation`, `achieved_goal`, `desired_goal`).
"""

from kaoffline.policies.base import ExplorationWrapper, Policy, PolicyError, RandomPolicy
from kaoffline.policies.factory import load_policy, make_policy
from kaoffline.policies.scripted import PushExpert, SlideExpert, scripted_policy

__all__ = [
    "ExplorationWrapper",
    "Policy",
    "PolicyError",
    "PushExpert",
    "RandomPolicy",
    "SlideExpert",
    "load_policy",
    "make_policy",
    "scripted_policy",
]
