"""The last of the old shim: kaoffline/reproduce/driver.py and trial.py still import
`write_json_atomic` through it. Import it from `kaoffline.data.atomic`; once they do, delete this."""

from kaoffline.data.atomic import write_json_atomic

__all__ = ["write_json_atomic"]
