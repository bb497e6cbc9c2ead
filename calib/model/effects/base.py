"""The effect contract: one Effect record per plugin module, registered by name."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from calib.model.effects.changes import Changes


def _no_check(params: dict, spec) -> None:
    return None


@dataclass(frozen=True)
class Effect:
    """A physical effect a study can switch on.

    params: {param: (default, low, high, unit)}; strength: the parameter diagnose fits; probe: a strength
    large enough to see in a pile, inside [low, high]; nested: some strength reproduces the base model
    (`null`, default 0.0); bounded: the strength cannot pass its null (False: it may go either side);
    conditions: measured conditions read from spec.conditions; changes(params, spec)
    returns the named Changes; check(params, spec) raises UserError for a set LIGGGHTS would refuse.
    base_map(params, spec) -> {base parameter: value}: for an effect that acts only by changing base
    parameters per condition, the base values that reproduce it at that spec (None: it does more, e.g.
    changes the grains, the contact law or a pair value no base parameter sets). The diagnosis then
    takes its signature by the chain rule from the response to those parameters, without probe piles.
    """

    name: str
    params: dict
    strength: str
    probe: float
    nested: bool
    explanation: str
    changes: Callable[[dict, object], Changes]
    conditions: tuple = ()
    bounded: bool = True
    null: Callable[[object], float] | None = None
    check: Callable[[dict, object], None] = field(default=_no_check)
    base_map: Callable[[dict, object], dict] | None = None

    def null_strength(self, spec=None) -> float:
        return float(self.null(spec)) if self.null is not None else 0.0

    # the upper-case names the rest of the code has always read
    NAME = property(lambda self: self.name)
    PARAMS = property(lambda self: self.params)
    STRENGTH = property(lambda self: self.strength)
    PROBE = property(lambda self: self.probe)
    NESTED = property(lambda self: self.nested)
    CONDITIONS = property(lambda self: self.conditions)
    EXPLANATION = property(lambda self: self.explanation)
    BOUNDED = property(lambda self: self.bounded)
