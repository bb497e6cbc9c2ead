"""Provenance of recorded piles and the hand-written change notes of a bench table."""

from __future__ import annotations

from pathlib import Path

FIXED_DECK = "fixed deck (#11)"
OLD_DECK = "old deck (before #11)"
CHANGES = "## Changes"


def deck_of(spec_json: dict) -> str:
    """Which deck a run was made on, from its spec.json: spec_version 2 and later are runs of the deck that
    keeps atom IDs (`delete_atoms ... compress no`) with run settings from one owner (#11); no
    spec_version means a run from before #11 (atom IDs renumbered at every check)."""
    return FIXED_DECK if spec_json.get("spec_version", 1) >= 2 else OLD_DECK


def decks(labels) -> str:
    """One label for a group of runs: the deck if they share it, else 'mixed decks'."""
    found = sorted(set(labels))
    return found[0] if len(found) == 1 else "mixed decks: " + ", ".join(found)


def kept_changes(md: Path) -> list[str]:
    """The '## Changes' section of an existing table (hand-written: what moved, by how much and why), so
    that regenerating the table keeps it; [] when there is none."""
    if not md.is_file():
        return []
    lines = md.read_text().splitlines()
    if CHANGES not in lines:
        return []
    return lines[lines.index(CHANGES) :]
