"""The configuration as a file a person keeps: TOML with each key's unit and
allowed values as comments (``--print-config``), and calibrations that
change only their own keys of an existing ``teapluck.toml``, keeping the
user's comments, order and formatting (tomlkit)."""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from teapluck.runtime.config import Config, ConfigError, allowed, read_toml


def describe(f: dataclasses.Field) -> str:
    """One key in words: unit; allowed values (and why); rule; what it is."""
    m = f.metadata
    bounds = allowed(f)
    if bounds and m.get("why"):
        bounds += f" ({m['why']})"
    if m.get("rule"):
        bounds = "; ".join(x for x in (bounds, m["rule"]) if x)
    return "; ".join(x for x in (m.get("unit", ""), bounds, m.get("doc", "")) if x)


def to_toml(cfg: Config, comments: bool = False) -> str:
    """``cfg`` as TOML; ``comments`` adds a comment to every section and
    key. Either loads back to the same configuration."""
    lines: list[str] = []
    for sf in dataclasses.fields(cfg):
        sec = getattr(cfg, sf.name)
        if comments and type(sec).__doc__:
            lines.append("# " + " ".join(type(sec).__doc__.split("\n\n")[0].split()))
        lines.append(f"[{sf.name}]")
        for f in dataclasses.fields(sec):
            line = f"{f.name} = {toml_value(getattr(sec, f.name))}"
            text = describe(f) if comments else ""
            lines.append(f"{line}  # {text}" if text else line)
        lines.append("")
    return "\n".join(lines)


def toml_value(v: Any) -> str:
    """One value in TOML syntax."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def save_config(cfg: Config, path: str | Path) -> None:
    """Write the whole configuration, commented, as TOML (atomically: a
    crash never leaves half a file)."""
    _write(Path(path), to_toml(cfg, comments=True))


def update_config_file(path: str | Path, changes: dict[str, dict[str, Any]]) -> Config:
    """Set only the keys in ``changes`` (``{"positioner": {"homography":
    ...}}``) in the TOML file at ``path``, keeping everything else of it as
    written: comments, order, formatting, keys left at their defaults. A
    missing file is created with just these keys. The result must be a valid
    configuration (else :class:`ConfigError` and the file is untouched);
    returns it."""
    import tomlkit
    from tomlkit.exceptions import TOMLKitError

    p = Path(path)
    if p.exists():
        read_toml(p)  # the same one-line errors as loading it (not TOML, too big, a directory)
        try:
            doc = tomlkit.parse(p.read_text(encoding="utf-8"))
        except TOMLKitError as e:
            raise ConfigError(f"{p}: not valid TOML: {e}") from None
    else:
        doc = tomlkit.document()
    for sec, values in changes.items():
        if sec not in doc:
            doc.add(sec, tomlkit.table())
        table = doc[sec]
        if not isinstance(table, dict):
            raise ConfigError(f"{p}: [{sec}] must be a table")
        for k, v in values.items():
            table[k] = v
    text = tomlkit.dumps(doc)
    cfg = Config.from_dict(tomlkit.parse(text).unwrap(), str(p))
    _write(p, text)
    return cfg


def _write(p: Path, text: str) -> None:
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    if p.exists():
        os.chmod(tmp, p.stat().st_mode & 0o7777)
    tmp.replace(p)
