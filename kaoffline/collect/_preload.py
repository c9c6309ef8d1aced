"""Imported once by the worker pool's fork server, so that every worker starts with the
simulator stack and the worker functions already loaded."""

import kaoffline.collect.collector  # noqa: F401  (the functions workers run)
from kaoffline.envs.fetch import register_fetch_envs

register_fetch_envs()
