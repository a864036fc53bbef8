"""The one family of user errors: bad input the user can fix, never a bug.

Every layer raises a subclass of `UserError` (or an `OSError` about a path) for a bad config, bad
data, bad weights, a bad path or a missing device; the `pixarmesh` command turns each into one line,
`error: <what, where, how to fix>`, with exit code 2 (`pixarmesh.cli.main`). Anything else is a bug
and keeps its traceback. A message names the key, file or value and says what was expected.

This module imports nothing: every layer may use it.
"""

from __future__ import annotations

__all__ = ["UserError", "OutputExistsError", "DeviceError"]


class UserError(Exception):
    """Bad input the user can fix: printed by the CLI as `error: ...`, exit code 2."""


class OutputExistsError(UserError, FileExistsError):
    """An output folder holds files this command did not write (pass --overwrite to replace only its own)."""


class DeviceError(UserError):
    """A torch device that does not exist on this machine (e.g. `--device cuda` without CUDA)."""
