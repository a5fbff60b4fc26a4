"""``rig export ID DIR [--db PATH]``: write a stored sweep as a sweep folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.store.errors import StoreError



def default_db() -> Path:
    """The store the CLI uses without --db: the service's ``[service] database`` (config/rig.toml)."""
    from rig.settings import load_settings

    return Path(load_settings().service.database)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="write a stored sweep as a sweep folder (export files + sweep.csv)",
        description="Write stored sweep ID into the new or empty folder DIR in the layout of spec measurements.md.",
    )
    p.add_argument("id", type=int, metavar="ID", help="sweep id (see the service's sweep list)")
    p.add_argument("dir", type=Path, metavar="DIR", help="folder to create; must not exist or be empty")
    p.add_argument("--db", type=Path, default=None, help="the store (default: [service] database of config/rig.toml)")
    p.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from rig.store.folders import export_sweep
    from rig.store.store import Store

    db = args.db or default_db()
    if not db.is_file():
        # Never create an empty store by mistyping its name.
        raise StoreError(db, f"export sweep {args.id}", "there is no database file here (use --db PATH)")
    with Store(db) as store:
        sweep = store.get_sweep(args.id, curves=False)
        manifest, runs = export_sweep(store, args.id, args.dir)
    n_points = len({(r.frequency_hz, r.command_pct) for r in runs})
    print(f"sweep {args.id} ({sweep['label']}, {sweep['state']}): {len(runs)} runs of "
          f"{n_points} points written to {manifest.parent}")
    return 0
