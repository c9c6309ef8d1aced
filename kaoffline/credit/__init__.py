"""The paper's credit assignment (section III-B): labels, differential table, key action,
CA_1, CA_2 and the zone-adaptive strategy; the registry of strategies and their settings
(`strategies`); credit over whole episodes under the two goal variants (`episodes`). Pure numpy; no I/O."""

from kaoffline.credit.batched import (
    assign_ca1_batch,
    assign_ca2_batch,
    detect_key_actions,
    differential_tables,
    key_action_candidates_batch,
)
from kaoffline.credit.core import (
    R_FAILURE,
    R_SUCCESS,
    assign_ca1,
    assign_ca2,
    assign_zone,
    ca1_steps,
    ca2_steps,
    converted_rewards,
    detect_key_action,
    differential_table,
    key_action_candidates,
    reward_labels,
)
from kaoffline.credit.decisive import Decisive, decisive_step, decisive_steps
from kaoffline.credit.episodes import VARIANTS, credit_episodes, variant_goals_and_rewards
from kaoffline.credit.strategies import (
    CREDITING_STRATEGIES,
    PARAMS,
    STRATEGY_NAMES,
    CreditConfig,
    CreditError,
    Strategy,
    assign,
    register,
    strategy,
    unregister,
)

__all__ = [
    "CREDITING_STRATEGIES", "PARAMS", "R_FAILURE", "R_SUCCESS", "STRATEGY_NAMES", "VARIANTS", "CreditConfig",
    "CreditError", "Decisive", "Strategy", "assign", "assign_ca1", "assign_ca1_batch", "assign_ca2", "assign_ca2_batch",
    "assign_zone", "ca1_steps", "decisive_step", "decisive_steps", "ca2_steps", "converted_rewards", "credit_episodes",
    "detect_key_action", "detect_key_actions", "differential_table", "differential_tables", "key_action_candidates",
    "key_action_candidates_batch", "register", "reward_labels", "strategy", "unregister", "variant_goals_and_rewards",
]
