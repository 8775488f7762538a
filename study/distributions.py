"""Where a study's stems and settings come from: a TOML file and CLI flags.

A study file (``--stems FILE.toml``)::

    [stems]                      # StemDistribution: uniform ranges [lo, hi]
    diameter_mm = [0.8, 2.5]
    stiffness = [18.0, 32.0]     # N/mm, transverse
    friction = [0.45, 0.7]       # jaw on stem, static
    strength_per_mm = [1.2, 1.8] # N of tensile strength per mm of diameter (+ 0.4 N)
    crush_base = [5.0, 7.0]      # N (+ 1.5 N per mm of diameter)
    placement_sigma_mm = 0.7     # positioning error along the stem, 1 sigma

    [trial]                      # TrialParams fields
    clamp_mode = "force"
    noise_n = 0.01
    latency_ms = 0.0

    [control]                    # any section of teapluck.toml: controller overrides
    pull_mm_s = 10.0

    [physics]                    # FingerParams overrides (the simulated finger)
    gripper_stiffness = 148.0

Flags given on the command line override the file.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from teapluck.drivers.physics import FingerParams, StemDistribution
from teapluck.runtime.config import Config, read_toml
from teapluck.study.trial import TrialParams
from teapluck.vocab.errors import ConfigError

RANGE_FIELDS = ("diameter_mm", "stiffness", "friction", "strength_per_mm", "crush_base")
_TRIAL_FIELDS = {f.name for f in dataclasses.fields(TrialParams)} - {"stems", "overrides", "finger"}


def parse_range(key: str, text: str) -> tuple[float, float]:
    """``"0.8,2.5"`` -> (0.8, 2.5); a single number is a point range."""
    try:
        parts = [float(x) for x in str(text).split(",")]
    except ValueError as e:
        raise ConfigError(f"{key}: expected LO,HI numbers, got {text!r}") from e
    if len(parts) == 1:
        parts *= 2
    if len(parts) != 2 or parts[0] > parts[1]:
        raise ConfigError(f"{key}: expected LO,HI with LO <= HI, got {text!r}")
    return parts[0], parts[1]


def check_stems(d: StemDistribution) -> StemDistribution:
    """Reject ranges the physics cannot take (the message names the key)."""
    for k in RANGE_FIELDS:
        lo, hi = getattr(d, k)
        if not 0 < lo <= hi:
            raise ConfigError(f"stems.{k}: need 0 < lo <= hi, got [{lo}, {hi}]")
    if d.placement_sigma_mm < 0:
        raise ConfigError("stems.placement_sigma_mm: must be >= 0")
    return d


def stems_from_dict(d: dict[str, Any], base: StemDistribution | None = None,
                    where: str = "stems") -> StemDistribution:
    known = {f.name for f in dataclasses.fields(StemDistribution)}
    kw: dict[str, Any] = {}
    for k, v in d.items():
        if k not in known:
            raise ConfigError(f"{where}: unknown key stems.{k} (known: {', '.join(sorted(known))})")
        if k in RANGE_FIELDS:
            if not (isinstance(v, (list, tuple)) and len(v) == 2):
                raise ConfigError(f"{where}: stems.{k} must be [lo, hi]")
            kw[k] = (float(v[0]), float(v[1]))
        else:
            kw[k] = float(v)
    return check_stems(dataclasses.replace(base or StemDistribution(), **kw))


def params_from_toml(path: str | Path, base: TrialParams | None = None) -> TrialParams:
    """A study file -> :class:`TrialParams` (see the module docstring)."""
    p = Path(path)
    data = read_toml(p, "study file")
    params = base or TrialParams()
    if "stems" in data:
        params = params.with_(stems=stems_from_dict(data.pop("stems"), params.stems, str(p)))
    trial = data.pop("trial", {})
    for k in trial:
        if k not in _TRIAL_FIELDS:
            raise ConfigError(f"{p}: unknown key trial.{k} (known: {', '.join(sorted(_TRIAL_FIELDS))})")
    if trial:
        params = params.with_(**trial)
    phys = data.pop("physics", {})
    known = {f.name for f in dataclasses.fields(FingerParams)}
    for k in phys:
        if k not in known:
            raise ConfigError(f"{p}: unknown key physics.{k}")
    if phys:
        params = params.with_(finger=tuple(sorted({**dict(params.finger), **phys}.items())))
    overrides = [(f"{sec}.{k}", v) for sec, vals in data.items() for k, v in
                 (vals.items() if isinstance(vals, dict) else [])]
    if overrides:
        params = params.with_(overrides=params.overrides + tuple(overrides))
    Config().update(dict(data), str(p))  # unknown sections/keys, named with the file
    params.config()  # ranges
    return params
