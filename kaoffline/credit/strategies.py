"""The credit-assignment strategies in one place: name -> batched assign function and the settings
it reads (D = distribution_length, O = offset_length, min_nominations), their defaults and checks.

`ka annotate`, `ka train policy`, the trainer's minibatch credit, the annotated-dataset check of
`kaoffline.rl.datasets` and the `ka reproduce` spec take their choices from here. Adding a strategy
is one function and one entry:

    def credit_key_only(rewards, keys, goals, cfg):      # (E, T), (E,), (E, T, 3), CreditConfig
        credited = keys[:, None] == np.arange(rewards.shape[1])
        return np.where(credited, np.float32(cfg.r_s), rewards).astype(np.float32), credited

    register(Strategy("key-only", credit_key_only, ("min_nominations",), "r_s at the key action only"))

An assign function gets the (E, T) rewards of E episodes under one goal each, their (E,) key
actions (-1: none, the rewards stay) and goals (E, T, 3), and returns (rewards', credited mask).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import numpy as np

from kaoffline.credit.batched import assign_ca1_batch, assign_ca2_batch
from kaoffline.credit.core import R_FAILURE, R_SUCCESS
from kaoffline.envs.zones import goal_zone
from kaoffline.errors import KaError
from kaoffline.settings import check_fields, setting


class CreditError(KaError, ValueError):
    """A bad credit-assignment setting: one line naming the option, the value and what was expected."""


@dataclass(frozen=True)
class Strategy:
    name: str
    assign: (
        Callable  # (rewards (E, T), keys (E,), goals (E, T, 3), cfg) -> (rewards' (E, T) float32, credited (E, T) bool)
    )
    params: tuple[str, ...]  # the CreditConfig settings its rewards depend on (an annotated dataset must match them)
    help: str
    credits: bool = True  # False (`none`): the rewards stay HER's; no predictor, nothing to annotate
    # "predicted": the predictor's key action (eq. 1); "decisive": the episode's decisive step,
    # found by replaying it (the oracle strategies: detection made perfect)
    keys: str = "predicted"


_REGISTRY: dict[str, Strategy] = {}


class _Names(Sequence):
    """The registered names, read when used (a strategy registered later is in)."""

    def __init__(self, crediting_only: bool):
        self.crediting_only = crediting_only

    def _names(self) -> tuple[str, ...]:
        return tuple(n for n, s in _REGISTRY.items() if s.credits or not self.crediting_only)

    def __getitem__(self, i):
        return self._names()[i]

    def __len__(self) -> int:
        return len(self._names())

    def __eq__(self, other) -> bool:
        return isinstance(other, Sequence) and tuple(self) == tuple(other)

    def __repr__(self) -> str:
        return repr(self._names())


STRATEGY_NAMES = _Names(crediting_only=False)  # none, ca1, ca2, zone, ...: `--ca`
CREDITING_STRATEGIES = _Names(crediting_only=True)  # ca1, ca2, zone, ...: `--strategy` of `ka annotate`


def strategy(name: str) -> Strategy:
    if name not in _REGISTRY:
        raise CreditError(f"strategy {name!r}: expected one of {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def register(s: Strategy) -> Strategy:
    """Add a strategy; its name must be new and its params CreditConfig settings."""
    known = {f.name for f in fields(CreditConfig)} - {"strategy"}
    if s.name in _REGISTRY:
        raise ValueError(f"credit strategy {s.name!r} is already registered")
    if s.keys not in ("predicted", "decisive"):
        raise ValueError(f"credit strategy {s.name!r}: keys {s.keys!r}, expected 'predicted' or 'decisive'")
    if not set(s.params) <= known:
        raise ValueError(
            f"credit strategy {s.name!r}: params {sorted(set(s.params) - known)} are not CreditConfig settings"
        )
    _REGISTRY[s.name] = s
    return s


def unregister(name: str) -> None:
    del _REGISTRY[name]


# -- the settings -------------------------------------------------------------------------------------
@dataclass
class CreditConfig:
    """How rewards are reassigned: the strategy and every setting a strategy may read."""

    strategy: str = setting("ca1", "the credit-assignment strategy", choices=lambda: tuple(CREDITING_STRATEGIES))
    distribution_length: int = setting(
        5, "D of CA_1: the key action and the D - 1 actions before it are credited (the paper's Push setting)", min=1
    )
    offset_length: int | None = setting(
        None,
        "O of CA_2: at most O actions from the key action on are credited; "
        "auto: all of them up to the first success (the paper)",
        none="auto",
        min=1,
        metavar="{auto,N}",
    )
    min_nominations: int = setting(
        2, "nominations a key-action candidate needs to be the key action (the paper: 2)", min=1
    )
    r_s: float = setting(R_SUCCESS, "the success reward", cli=False)
    r_f: float = setting(R_FAILURE, "the failure reward", cli=False)
    threshold: float = setting(0.05, "the Fetch distance threshold, for the hindsight goal's rewards", cli=False)

    def validate(self) -> None:
        check_fields(self, CreditError)


# the settings strategies may read (a Strategy's params are among them); their defaults and
# checks (`min`, `none`) are CreditConfig's fields, which PolicyTrainConfig takes over
PARAMS = ("distribution_length", "offset_length", "min_nominations")


def assign(rewards: np.ndarray, keys: np.ndarray, goals: np.ndarray, cfg) -> tuple[np.ndarray, np.ndarray]:
    """The strategy `cfg.strategy` over (E, T) rewards: (rewards', credited)."""
    return strategy(cfg.strategy).assign(rewards, keys, goals, cfg)


# -- the strategies -----------------------------------------------------------------------------------
def credit_none(rewards, keys, goals, cfg):
    return np.array(rewards, dtype=np.float32, copy=True), np.zeros(np.shape(rewards), bool)


def credit_ca1(rewards, keys, goals, cfg):
    return assign_ca1_batch(rewards, keys, cfg.distribution_length, cfg.r_s, cfg.r_f)


def credit_ca2(rewards, keys, goals, cfg):
    return assign_ca2_batch(rewards, keys, cfg.offset_length, cfg.r_s)


def credit_zone(rewards, keys, goals, cfg):
    """Per episode by its goal's zone (section IV-B-5): CA_1 near, CA_2 far."""
    near = goal_zone(goals[:, 0, :]) == "near"
    r1, c1 = credit_ca1(rewards, np.where(near, keys, -1), goals, cfg)
    r2, c2 = credit_ca2(rewards, np.where(near, -1, keys), goals, cfg)
    return np.where(near[:, None], r1, r2), c1 | c2


register(Strategy("none", credit_none, (), "no credit assignment: HER's rewards", credits=False))
register(
    Strategy(
        "ca1",
        credit_ca1,
        ("distribution_length", "min_nominations"),
        "CA_1 (eq. 2): decreasing rewards to the key action and the D - 1 before it",
    )
)
register(
    Strategy(
        "ca2",
        credit_ca2,
        ("offset_length", "min_nominations"),
        "CA_2 (Fig. 8): r_s from the key action up to the first success, at most O actions",
    )
)
register(
    Strategy(
        "zone",
        credit_zone,
        ("distribution_length", "offset_length", "min_nominations"),
        "CA_1 for goals the arm reaches (near zone), CA_2 beyond (far zone)",
    )
)
# the upper bound of the method: CA_1 / CA_2 around the step the simulator says decided the episode
register(
    Strategy(
        "oracle-ca1",
        credit_ca1,
        ("distribution_length",),
        "CA_1 around the decisive step (found by replay) instead of the predicted key action",
        keys="decisive",
    )
)
register(
    Strategy(
        "oracle-ca2",
        credit_ca2,
        ("offset_length",),
        "CA_2 from the decisive step (found by replay) instead of the predicted key action",
        keys="decisive",
    )
)
