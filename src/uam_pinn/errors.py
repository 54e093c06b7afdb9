"""The one base class of errors a user can fix: each is reported as one ``error:`` line.

Every package may import this module (it imports nothing); stage scripts and the CLI catch
``UserError`` and print its message without a traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """Bad params, data, model files or requests: the message is one line naming the thing
    and what is allowed."""
