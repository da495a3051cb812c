"""Lines of text in a command's human-readable output."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.console import Console
    from rich.text import Text


def say(console: Console, text: str | Text) -> None:
    """Print ``text`` as one line, never wrapped by rich.

    Off a terminal the console has a fixed width, and rich would break a long
    summary line at that width, between a number and its unit; a line kept
    whole reads (and greps) as one, and a terminal wraps it at its own edge.
    ``text`` is plain: square brackets from a log are not taken as markup.
    """
    console.print(text, soft_wrap=True, markup=False)
