"""Catalogue of physical effects a study can switch on: each a module with `apply(ctx, params, spec)`."""

from __future__ import annotations

import importlib

from ..errors import UserError

CATALOGUE: tuple[str, ...] = ()


def get_effect(name: str):
    """The effect module `calib.effects.<name>` (dashes become underscores)."""
    if name not in CATALOGUE:
        raise UserError(f"effect {name!r}: unknown (known: {', '.join(CATALOGUE) or 'none yet'}); "
                        "see `snowcal effects`")
    return importlib.import_module(f"calib.effects.{name.replace('-', '_')}")
