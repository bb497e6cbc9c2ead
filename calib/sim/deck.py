"""Render LIGGGHTS decks from Jinja templates; every value is typed, so study text never becomes a command.

The strict environment and its typed filters live in calib.templating (the study-file template uses them too).
"""

from calib.templating import DeckValueError, environment, render

__all__ = ["DeckValueError", "environment", "render"]
