"""Model overlays: a small TOML file of parameter values laid over the baseline config.

``rig diagnose DIR --save-model FILE.toml`` writes one from a diagnosis; ``rig simulate --model
FILE.toml`` and ``rig serve --model FILE.toml`` read one. The file has the config's own tables,
``[model]`` (the spec's §1 parameters) and ``[extensions]`` (§6 and the wider catalogue), holding
only the values that differ from the baseline; comments say where they came from. A bad file is
refused with one line naming the file and the key.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Mapping, Sequence

from rig.errors import ConfigError, not_text
from rig.model.params import RigParams, make_params

TABLES = ("model", "extensions")
_FIELDS = list(RigParams.model_fields)
# The spec's table (§1) ends with plc_period; the extensions follow it.
BASELINE_FIELDS = tuple(_FIELDS[: _FIELDS.index("plc_period") + 1])
FIXED = ("plc_period",)  # the PLC's cycle: never part of an overlay


def read_overlay(path: str | Path) -> dict[str, float]:
    """{parameter: value} from an overlay file; ConfigError names the file and the key."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"model overlay {path}: no such file") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"model overlay {path}: {err}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(not_text(f"model overlay {path}", err, "a TOML overlay (rig diagnose --save-model)")) from None
    except OSError as err:
        raise ConfigError(f"model overlay {path}: {err.strerror}") from None
    out: dict[str, float] = {}
    for key in data:
        if key not in TABLES:
            raise ConfigError(f"model overlay {path}: [{key}] is not a table of an overlay (only [model] and [extensions])")
    for table in TABLES:
        section = data.get(table, {})
        if not isinstance(section, dict):
            raise ConfigError(f"model overlay {path}: {table} must be a table ([{table}])")
        for key, value in section.items():
            where = f"model overlay {path}: [{table}] {key}"
            if key not in RigParams.model_fields:
                raise ConfigError(f"{where} is not a model parameter; known: {', '.join(_FIELDS)}")
            if key in FIXED:
                raise ConfigError(f"{where}: the PLC's cycle time is not a model parameter an overlay may change")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{where} = {value!r} is not a finite number")
            if key in out:
                raise ConfigError(f"{where} is given in both [model] and [extensions]")
            out[key] = float(value)
    if not out:
        raise ConfigError(f"model overlay {path}: it sets no parameter")
    return out


def apply_overlay(params: RigParams, overlay: Mapping[str, float], where: str) -> RigParams:
    """``params`` with the overlay's values, validated (ConfigError names ``where`` and the parameter)."""
    return make_params({**params.model_dump(), **overlay}, where=where)


def load_overlay(params: RigParams, path: str | Path) -> tuple[RigParams, dict[str, float]]:
    """(the baseline with the file's values, the values) ready to use."""
    overlay = read_overlay(path)
    return apply_overlay(params, overlay, f"model overlay {path}"), overlay


def overlay_text(values: Mapping[str, float], comments: Sequence[str] = ()) -> str:
    """The TOML of an overlay: ``values`` in their tables, each with full precision (repr)."""
    lines = ["# " + " ".join(str(c).split()) for c in comments]
    for table in TABLES:
        keys = [k for k in values if (k in BASELINE_FIELDS) == (table == "model")]
        if keys:
            lines += ["", f"[{table}]"] + [f"{k} = {float(values[k])!r}" for k in keys]
    return "\n".join(lines).lstrip("\n") + "\n"


def write_overlay(path: str | Path, values: Mapping[str, float], comments: Sequence[str] = ()) -> Path:
    path = Path(path)
    for k, v in values.items():
        if k not in RigParams.model_fields or k in FIXED or not math.isfinite(float(v)):
            raise ConfigError(f"model overlay {path}: {k} = {v!r} cannot be written")
    text = overlay_text(values, comments)
    back = {k: v for t in tomllib.loads(text).values() for k, v in t.items()}
    if back != {k: float(v) for k, v in values.items()}:  # what is written must read back as the same values
        raise ConfigError(f"model overlay {path}: the values would not read back as written; nothing was written")
    path.write_text(text, encoding="utf-8")
    return path
