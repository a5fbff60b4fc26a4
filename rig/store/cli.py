"""``rig export ID DIR [--db PATH]``: write a stored sweep as a sweep folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.store.errors import NotFoundError, StoreError

# where ``rig demo`` keeps its store (its ``--data`` default, var/demo, + demo.db): named when an
# export without --db finds nothing, since the demo's sweeps are not in the service's store
DEMO_DB = Path("var/demo/demo.db")


def default_db() -> Path:
    """The store the CLI uses without --db: the service's ``[service] database`` (config/rig.toml)."""
    from rig.settings import load_settings

    return Path(load_settings().service.database)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "export",
        help="write a stored sweep as a sweep folder (export files + sweep.csv)",
        description="Write stored sweep ID into the new or empty folder DIR as a sweep folder: the VIBXPERT "
        "export files and sweep.csv, the layout `rig import` reads (docs/vibxpert.md, \"Sweep folders\"). "
        f"The sweeps of `rig demo` are in {DEMO_DB}: use --db {DEMO_DB}.",
    )
    p.add_argument("id", type=int, metavar="ID", help="sweep id (see the service's sweep list)")
    p.add_argument("dir", type=Path, metavar="DIR", help="folder to create; must not exist or be empty")
    p.add_argument("--db", type=Path, default=None, help=f"the store (default: [service] database of config/rig.toml; rig demo's: {DEMO_DB})")
    p.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from rig.store.folders import export_sweep
    from rig.store.store import Store

    db = args.db or default_db()
    searched = "the store --db names" if args.db else "the [service] database of the config, searched as --db was not given"
    if not db.is_file():
        # Never create an empty store by mistyping its name.
        raise StoreError(db, f"export sweep {args.id}",
                         f"there is no database file here ({searched}){_demo_hint(args.db)}; use --db PATH")
    with Store(db) as store:
        try:
            sweep = store.get_sweep(args.id, curves=False)
        except NotFoundError:
            ids = [s["id"] for s in store.list_sweeps()]
            held = f"it holds sweeps {_ranges(ids)}" if ids else "it holds no sweeps"
            raise NotFoundError(db, f"export sweep {args.id}",
                                f"there is no sweep {args.id} in this store ({searched}; {held}){_demo_hint(args.db)}") from None
        manifest, runs = export_sweep(store, args.id, args.dir)
    n_points = len({(r.frequency_hz, r.command_pct) for r in runs})
    print(f"sweep {args.id} ({sweep['label']}, {sweep['state']}): {len(runs)} runs of "
          f"{n_points} points written to {manifest.parent}")
    return 0


def _demo_hint(given: Path | None) -> str:
    """Where the demo's sweeps are, when the user did not name a store and the demo's exists."""
    if given is not None or not DEMO_DB.is_file():
        return ""
    return f"; the sweeps of `rig demo` are in {DEMO_DB} (add --db {DEMO_DB})"


def _ranges(ids: list[int]) -> str:
    """[1, 2, 3, 5] -> '1-3, 5'."""
    out: list[str] = []
    for i in sorted(ids):
        if out and out[-1].split("-")[-1] == str(i - 1):
            out[-1] = f"{out[-1].split('-')[0]}-{i}"
        else:
            out.append(str(i))
    return ", ".join(out)
