"""The errors a user can cause: each carries a one-line message naming what was wrong."""

from kaoffline.collect.collector import CollectError
from kaoffline.data.schema import DataError
from kaoffline.envs.fetch import EnvError
from kaoffline.policies.base import PolicyError

KaError = (CollectError, DataError, EnvError, PolicyError, OSError)
