"""Offline objectives, one registry: `ka train policy --mode offline --objective NAME`.

Each objective is one update of the agent on a HER (+CA) minibatch, in its own module here, with
its paper's equation written out in `kaoffline.rl.losses`. No torch at import: the command line
reads the names and help. Adding one is a module with `update(agent, batch, cfg, loss_scale, state)
-> (critic loss, actor loss)` (and `new_state(cfg, agent)` if it keeps one across updates: with
`cycle_done(agent)` if it has targets of its own, stepped with the agent's once per cycle) and one
`register` line below (`options`: the objective-specific settings it reads; an objective with a
critic reads CRITIC_OPTIONS too):

    register(Objective("bc", "behaviour cloning", module="bc", critic=False, relabel_all=False))

Credit assignment enters through the critic's rewards (the batch's `r`), so an objective without a
critic (`critic=False`) trains on no rewards at all and refuses `--ca`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

# the critic's target networks' settings: read by every objective that trains a critic
CRITIC_OPTIONS = ("polyak", "clip_return")


@dataclass(frozen=True)
class Objective:
    name: str
    help: str
    module: str  # kaoffline.rl.objectives.<module> holds `update`
    critic: bool = True  # trains a critic on the minibatch's rewards (where credit assignment enters)
    # every goal relabelled with a future achieved goal (GCSL's hindsight relabelling), whatever --her
    relabel_all: bool = False
    bf16: bool = False  # has a bf16 path (the hand-written backprop); others run fp32
    # the objective-specific training settings (PolicyTrainConfig fields) it reads: an objective
    # that does not read one refuses it when set away from its default, rather than ignoring it
    options: tuple[str, ...] = ()

    @property
    def settings(self) -> tuple[str, ...]:
        """Every training setting it reads beyond the common ones: its options, and a critic's."""
        return self.options + (CRITIC_OPTIONS if self.critic else ())

    def _module(self):
        return importlib.import_module(f"kaoffline.rl.objectives.{self.module}")

    def new_state(self, cfg, agent=None):
        """What the objective keeps across updates (saved with the checkpoint: `state_dict` and
        `load_state_dict`), from its module's `new_state(cfg, agent)`; None for most."""
        make = getattr(self._module(), "new_state", None)
        return make(cfg, agent) if make else None

    @staticmethod
    def cycle_done(agent, state) -> None:
        """After the agent's targets' polyak step: the state's own targets take theirs."""
        if state is not None and hasattr(state, "cycle_done"):
            state.cycle_done(agent)

    def update(self, agent, batch: dict, cfg, loss_scale: float, state=None) -> tuple[float, float]:
        return self._module().update(agent, batch, cfg, loss_scale, state=state)


_REGISTRY: dict[str, Objective] = {}
OBJECTIVE_NAMES: list[str] = []  # the registry's names, in order (the CLI's choices, read when used)


def register(obj: Objective) -> None:
    _REGISTRY[obj.name] = obj
    OBJECTIVE_NAMES[:] = list(_REGISTRY)


def objective(name: str) -> Objective:
    return _REGISTRY[name]


def objective_options() -> dict[str, list[str]]:
    """Each objective-specific setting (CRITIC_OPTIONS included) -> the objectives that read it, in
    registry order."""
    readers: dict[str, list[str]] = {}
    for obj in _REGISTRY.values():
        for key in obj.settings:
            readers.setdefault(key, []).append(obj.name)
    return readers


def misplaced_option(name: str, settings: dict, defaults: dict) -> tuple[str, list[str]] | None:
    """The first objective-specific setting in `settings` (set away from `defaults`) that objective
    `name` does not read, with the objectives that do; None when there is none."""
    for key, readers in objective_options().items():
        if key in settings and name not in readers and settings[key] != defaults[key]:
            return key, readers
    return None


register(
    Objective(
        "ddpg", "DDPG+HER: critic by TD, actor by -Q (the online update)", "ddpg", bf16=True, options=("action_l2",)
    )
)
register(
    Objective(
        "td3bc",
        "DDPG+HER plus TD3+BC's normalised behaviour-cloning term (Fujimoto & Gu 2021, eq. 3)",
        "td3bc",
        bf16=True,
        options=("bc_alpha", "action_l2"),
    )
)
register(
    Objective(
        "td3bc-twin",
        "td3bc on TD3's critic (Fujimoto et al. 2018): twin critics, a smoothed target action, the actor "
        "every second update; TD3+BC as published (Fujimoto & Gu 2021, Alg. 1)",
        "td3bc_twin",
        options=("bc_alpha", "action_l2"),
    )
)
register(
    Objective(
        "gcsl",
        "goal-conditioned behaviour cloning on hindsight goals (Ghosh et al. 2019); no critic",
        "gcsl",
        critic=False,
        relabel_all=True,
    )
)
register(
    Objective(
        "wgcsl",
        "GCSL weighted by gamma^dt and a clipped exp advantage of a critic trained beside it "
        "(Yang et al. 2022); its best-advantage filter with --wgcsl-filter",
        "wgcsl",
        options=("wgcsl_beta", "wgcsl_clip", "wgcsl_filter", "wgcsl_filter_step"),
    )
)
