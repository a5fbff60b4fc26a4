"""Schema v6: an index that answers "when did this point's metrics last change" without reading the rows.
metrics.updated_at comes after curves_json (~90 KB a point) in the row, so max(updated_at) read
every curve's overflow pages: Store.sweep_version cost ~2 ms of CPU for 20 points, and the API
revalidates it after every commit of a sweep.

Released: never edit this script, databases in the field were built by it; a change is a new
version (docs/store.md, "Migrations").
"""

from __future__ import annotations

VERSION = 6

SQL = """
CREATE INDEX metrics_by_point_time ON metrics (point_id, updated_at);
"""
