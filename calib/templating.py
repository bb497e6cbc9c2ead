"""Strict Jinja templates (decks, study file): every value passes a typed filter, never becomes a command.

The bottom layer of the package (beside errors and resources): calib.sim.deck renders LIGGGHTS decks with it,
calib.model.presets renders the built-in study files.
"""

from __future__ import annotations

import math
import numbers
import re
from pathlib import Path

import jinja2

from calib.resources import data_dir

_WORD = re.compile(r"^[A-Za-z0-9_.\-/]+$")


class DeckValueError(ValueError):
    """A value that would not render as a plain number or keyword."""


def defined(value):
    """Let Jinja name a missing context variable instead of a filter calling it 'not a number'."""
    if isinstance(value, jinja2.Undefined):
        value._fail_with_undefined_error()
    return value


def num(value) -> str:
    """A finite real number, printed so LIGGGHTS reads it back exactly."""
    defined(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise DeckValueError(f"deck value {value!r} is not a number")
    value = float(value)
    if not math.isfinite(value):
        raise DeckValueError(f"deck value {value!r} is not finite")
    return repr(value)


def nums(values) -> str:
    defined(values)
    return " ".join(num(v) for v in values)


def integer(value) -> str:
    defined(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise DeckValueError(f"deck value {value!r} is not an integer")
    return str(int(value))


def word(value) -> str:
    """A keyword or identifier: letters, digits and _.-/ only (no spaces, newlines, $ or quotes)."""
    defined(value)
    text = str(value)
    if not _WORD.match(text):
        raise DeckValueError(f"deck word {text!r} has characters LIGGGHTS could misread")
    return text


def environment(template_dir: Path | None = None) -> jinja2.Environment:
    """A strict Jinja environment: undefined names fail, values pass through typed filters."""
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(template_dir or data_dir("templates"))),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        autoescape=False,
    )
    env.filters.update(num=num, nums=nums, int=integer, word=word, path=word)
    return env


def render(template: str, context: dict, template_dir: Path | None = None) -> str:
    """Render `template` (a file name in templates/) with `context`."""
    return environment(template_dir).get_template(template).render(**context)
