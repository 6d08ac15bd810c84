"""Messages the console's workers post back to the app (small dataclasses).

Textual's :class:`~textual.message.Message` initialises itself from ``__post_init__``,
so a dataclass subclass is a complete message.
"""

from __future__ import annotations

from dataclasses import dataclass

from textual.message import Message


@dataclass(eq=False, repr=False)
class ActionOutcome(Message):
    """An operator action finished: done (``ok``) or refused, with the text to log."""

    action: str
    ok: bool
    text: str


@dataclass(eq=False, repr=False)
class BackendFailed(Message):
    """The backend stopped (link lost for good, SITL exited): the reason to show."""

    reason: str
