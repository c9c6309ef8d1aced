"""The errors a user can cause: each carries a one-line message naming what was wrong.

`KaError` is their one base class; each stage derives its own (`DataError` for bad dataset and
file input, `TrainError`, `SpecError`, ...), and the command line prints any of them, or an
OSError, as one line. This module imports nothing, so every stage can import it.
"""


class KaError(Exception):
    """A request or input the user can fix: the message is one line naming the file or option, the
    field and what was expected."""
