"""Schema v7: a point of a target-amplitude sweep keeps its target and how far its run got
(JSON: target amplitude, valves, attempt, achieved, error, outcome); NULL for a command sweep's.

Released: never edit this script, databases in the field were built by it; a change is a new
version (docs/store.md, "Migrations").
"""

from __future__ import annotations

VERSION = 7

SQL = """
ALTER TABLE points ADD COLUMN target_json TEXT CHECK (target_json IS NULL OR json_valid(target_json));
"""
