"""Force-sensor calibration with reference weights (``teapluck-rig calibrate-force``).

The strain-gauge bridge reads ADC counts; the machine thinks in newtons (it
clamps to 4 N). Calibration ties the two: tare with nothing on the gauge,
hang each known mass in turn, average the raw readings, fit
``raw = zero_counts + counts_per_newton * F`` by least squares, and store the
gain and offset on the device (SET_CALIBRATION) and in ``teapluck.toml``.

Why the checks: a bridge that is overloaded, a weight still swinging, a
weight that slipped off, a reversed bridge or a non-linear amplifier all give
*a* line; only the residuals tell whether it means anything. The fit is
refused (with the reason) when a point deviates from the line by more than
``max_dev_fraction`` of full scale (1 %), when the curvature of a quadratic
through the points bows the curve that far from its chord, when the gain is
not positive, or when the ADC saturated.

The procedure is a library function taking a ``place_weight(mass_kg, i, n)``
callback: the command line prompts the operator; tests move the emulator's
load. Nothing here prints or prompts.
"""
from __future__ import annotations

import datetime as _dt
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from teapluck.rig.link import G, Link, RigError
from teapluck.runtime.config import Config
from teapluck.runtime.config_toml import update_config_file
from teapluck.vocab.commands import SetCalibration, Tare

PlaceWeight = Callable[[float, int, int], None]
"""``place_weight(mass_kg, index, count)``: return once ``mass_kg`` hangs on
the gauge (0: nothing on it). ``index`` is 0-based among ``count`` points."""

MAX_DEV_FRACTION = 0.01  # of full scale: a point further off the line than this rejects the fit
MIN_RISE_SPREADS = 20.0  # the heaviest weight must move the reading this many noise spreads

_MASS = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(g|kg|mg|N)?\s*$")


def parse_mass(text: str) -> float:
    """``100g``, ``0.1kg``, ``100`` (grams) or ``0.98N`` (a force, for a
    spring balance) -> kilograms. Raises :class:`RigError` naming the input."""
    m = _MASS.match(text)
    if not m:
        raise RigError(f"--weights: {text.strip()!r} is not a mass: write it as 100g, 0.1kg or 0")
    v, unit = float(m.group(1)), m.group(2) or "g"
    return {"g": v / 1000.0, "kg": v, "mg": v / 1e6, "N": v / G}[unit]


def parse_weights(text: str) -> list[float]:
    """A comma-separated list of masses (kilograms), zero first: the tare
    point is always measured, so a list without 0 gets one."""
    items = [t for t in text.split(",") if t.strip()]
    if not items:
        raise RigError("--weights: empty list; give e.g. 0,100g,400g")
    masses = [parse_mass(t) for t in items]
    if any(m < 0 for m in masses):
        raise RigError("--weights: masses must not be negative")
    nonzero = sorted({m for m in masses if m > 0})
    if not nonzero:
        raise RigError("--weights: need at least one non-zero mass besides the tare point")
    if len(nonzero) != sum(1 for m in masses if m > 0):
        raise RigError("--weights: a mass is listed twice; give each reference once")
    return [0.0] + [m for m in masses if m > 0]


@dataclass(frozen=True)
class CalPoint:
    """One reference: what hung on the gauge and what the ADC read."""

    mass_kg: float
    force_n: float
    raw_mean: float
    raw_std: float  # spread of the raw samples (1 sigma), counts
    n: int
    raw_min: int
    raw_max: int

    def to_dict(self) -> dict[str, float]:
        return {"mass_kg": self.mass_kg, "force_n": self.force_n, "raw_mean": self.raw_mean,
                "raw_std": self.raw_std, "n": self.n, "raw_min": self.raw_min, "raw_max": self.raw_max}


@dataclass
class CalibrationResult:
    """The fit, its quality, and why it was refused (``problems``; empty =
    accepted). ``warnings`` do not refuse it but should be read."""

    points: list[CalPoint]
    counts_per_newton: float
    zero_counts: float
    gain_stderr: float  # 1 sigma of the gain from the samples' spread, counts/N
    residuals_n: list[float]  # per point, newtons (measured - fit)
    residual_n: float  # RMS of the residuals
    max_dev_n: float
    full_scale_n: float
    limit_n: float  # max_dev_fraction x full scale
    curvature_counts_per_n2: float | None  # quadratic term (None with 2 points)
    bow_n: float | None  # how far that curvature bows the curve from its chord at mid-scale
    raw_min: int
    raw_max: int
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    verified_n: float | None = None  # device reading after SET_CALIBRATION, under the last weight

    @property
    def ok(self) -> bool:
        return not self.problems


def fit_calibration(points: Sequence[CalPoint], *, adc_bits: int = 12,
                    max_dev_fraction: float = MAX_DEV_FRACTION) -> CalibrationResult:
    """Least-squares line through the points, with the linearity checks
    (see the module docstring). Pure: no device involved."""
    if len(points) < 2:
        raise RigError("calibration needs at least two points (the tare and one weight)")
    f = np.array([p.force_n for p in points])
    raw = np.array([p.raw_mean for p in points])
    if np.ptp(f) <= 0:
        raise RigError("calibration needs at least two different masses")
    gain, zero = (float(v) for v in np.polyfit(f, raw, 1))
    fs = float(np.max(np.abs(f)))
    limit = max_dev_fraction * fs
    problems: list[str] = []
    warnings: list[str] = []
    top = (1 << adc_bits) - 1
    raw_min, raw_max = min(p.raw_min for p in points), max(p.raw_max for p in points)
    for p in points:
        if p.raw_max >= top or p.raw_min <= 0:
            problems.append(f"the ADC saturated at {_mass(p.mass_kg)} (raw {p.raw_min}..{p.raw_max} of "
                            f"0..{top}): use lighter weights or lower the bridge amplifier's gain")
    heavy = points[int(np.argmax(f))]
    rise = heavy.raw_mean - points[int(np.argmin(f))].raw_mean
    spread = max(1.0, max(p.raw_std for p in points))
    if gain > 0 and rise < MIN_RISE_SPREADS * spread:
        problems.append(f"{_mass(heavy.mass_kg)} raised the reading by only {rise:.1f} counts (the readings "
                        f"spread {spread:.1f}): was the weight hanging on the gauge? Is the amplifier's "
                        f"gain far too low?")
    if not gain > 0 or not math.isfinite(gain):
        problems.append(f"the raw reading did not rise with the load (gain {gain:.3g} counts/N): is the "
                        f"weight hanging on the gauge, is the sensor stuck, or is the bridge wired reversed?")
        gain_safe = 1.0
    else:
        gain_safe = gain
    resid = (raw - (zero + gain * f)) / gain_safe
    rms = float(np.sqrt(np.mean(resid ** 2)))
    max_dev = float(np.max(np.abs(resid)))
    sigma_mean = float(np.mean([p.raw_std / math.sqrt(max(p.n, 1)) for p in points]))
    sxx = float(np.sum((f - f.mean()) ** 2))
    stderr = sigma_mean / math.sqrt(sxx) if sxx > 0 else math.inf
    curv = bow = None
    distinct = len(set(np.round(f, 9)))
    if distinct >= 3:
        curv = float(np.polyfit(f, raw, 2)[0])
        bow = abs(curv) * fs * fs / 4.0 / gain_safe
    else:
        warnings.append("only two masses: linearity cannot be checked; use three or more "
                        "(e.g. 0,100g,200g,400g)")
    if gain > 0 and max_dev > limit:
        worst = points[int(np.argmax(np.abs(resid)))]
        problems.append(f"not linear enough: {_mass(worst.mass_kg)} is {max_dev * 1000:.1f} mN off the line, "
                        f"more than {100 * max_dev_fraction:g} % of full scale ({limit * 1000:.1f} mN of "
                        f"{fs:.3f} N); check that each weight hangs freely and the gauge is not overloaded, "
                        f"or the bridge/amplifier is non-linear")
    elif gain > 0 and bow is not None and bow > limit:
        problems.append(f"not linear enough: the readings curve ({curv:+.3g} counts/N^2), bowing "
                        f"{bow * 1000:.1f} mN from a straight line at mid-scale, more than "
                        f"{100 * max_dev_fraction:g} % of full scale ({limit * 1000:.1f} mN)")
    tare_std = points[0].raw_std
    for p in points[1:]:
        if tare_std > 0 and p.raw_std > 5 * tare_std and p.raw_std > 2:
            warnings.append(f"{_mass(p.mass_kg)}: the readings spread {p.raw_std:.1f} counts, against "
                            f"{tare_std:.1f} at the tare: the weight may still have been swinging "
                            f"(a longer --settle helps)")
    return CalibrationResult(list(points), gain, zero, stderr, [float(r) for r in resid], rms, max_dev,
                             fs, limit, curv, bow, raw_min, raw_max, problems, warnings)


def measure_point(link: Link, mass_kg: float, samples: int, settle_s: float) -> CalPoint:
    """Average ``samples`` raw readings taken after the weight settled."""
    got = link.collect(samples, settle_s=settle_s, timeout_s=max(5.0, 5 * samples / 1000))
    raw = np.array([s.raw for s in got], dtype=float)
    return CalPoint(mass_kg, mass_kg * G, float(raw.mean()), float(raw.std(ddof=1)) if len(raw) > 1 else 0.0,
                    len(raw), int(raw.min()), int(raw.max()))


def run_calibration(link: Link, masses_kg: Sequence[float], place_weight: PlaceWeight, *,
                    samples: int = 200, settle_s: float = 0.5, adc_bits: int | None = None,
                    max_dev_fraction: float = MAX_DEV_FRACTION) -> CalibrationResult:
    """Tare, measure each mass, fit. The device is not changed except for
    the tare; :func:`apply_calibration` stores an accepted fit."""
    if samples < 2:
        raise RigError(f"--samples: need at least 2 samples per point, got {samples}")
    masses = list(masses_kg)
    if not masses or masses[0] != 0.0:
        masses = [0.0] + [m for m in masses if m != 0.0]
    points: list[CalPoint] = []
    for i, m in enumerate(masses):
        place_weight(m, i, len(masses))
        if i == 0:
            link.send(Tare())  # zero the device's own reading: the live view starts at 0 N
        points.append(measure_point(link, m, samples, settle_s))
    bits = adc_bits if adc_bits is not None else int(link.finger.info.get("adc_bits", 12) or 12)
    return fit_calibration(points, adc_bits=bits, max_dev_fraction=max_dev_fraction)


def apply_calibration(link: Link, result: CalibrationResult, *, verify_samples: int = 100) -> float:
    """Send the fit to the device (SET_CALIBRATION) and read back the force
    under the weight still hanging (the last point): returns that reading,
    newtons. Raises :class:`RigError` if the fit was refused or the device's
    reading disagrees with the reference (the device did not take it)."""
    if not result.ok:
        raise RigError("refusing to store a rejected calibration: " + "; ".join(result.problems))
    link.send(SetCalibration(result.counts_per_newton, result.zero_counts))
    got = link.collect(verify_samples, timeout_s=5.0)
    reading = float(np.mean([s.newtons for s in got]))
    expect = result.points[-1].force_n
    tol = max(3 * result.limit_n, 0.02)
    if abs(reading - expect) > tol:
        raise RigError(f"after SET_CALIBRATION the device reads {reading:.3f} N under "
                       f"{_mass(result.points[-1].mass_kg)} ({expect:.3f} N expected): the weight moved, "
                       f"or the device did not apply the calibration; the device keeps this calibration "
                       f"until the next SET_CALIBRATION or a power cycle: calibrate again")
    result.verified_n = reading
    return reading


def store_calibration(cfg: Config, result: CalibrationResult, path: str | Path | None,
                      now: _dt.datetime | None = None) -> Config:
    """Write the fit into ``cfg.calibration`` (and, with ``path``, the file)."""
    if not result.ok:
        raise RigError("refusing to store a rejected calibration: " + "; ".join(result.problems))
    values = {"counts_per_newton": float(result.counts_per_newton), "zero_counts": float(result.zero_counts),
              "residual_n": float(result.residual_n), "raw_min": int(result.raw_min),
              "raw_max": int(result.raw_max),
              "date": (now or _dt.datetime.now(_dt.timezone.utc)).isoformat(timespec="seconds")}
    cfg.update({"calibration": values}, "calibration")
    if path is not None:  # only [calibration] changes in the file: the user's comments and order stay
        update_config_file(path, {"calibration": values})
    return cfg


def format_result(r: CalibrationResult) -> str:
    """The calibration table for the terminal."""
    rows = [f"{'mass':>8} {'force N':>8} {'raw mean':>9} {'spread':>7} {'n':>5} {'residual mN':>12}"]
    for p, res in zip(r.points, r.residuals_n):
        rows.append(f"{_mass(p.mass_kg):>8} {p.force_n:>8.4f} {p.raw_mean:>9.2f} {p.raw_std:>7.2f} "
                    f"{p.n:>5} {res * 1000:>12.2f}")
    rows.append("")
    rows.append(f"gain {r.counts_per_newton:.3f} counts/N (+/- {r.gain_stderr:.3f}), "
                f"zero {r.zero_counts:.2f} counts")
    rows.append(f"residual RMS {r.residual_n * 1000:.2f} mN, max {r.max_dev_n * 1000:.2f} mN "
                f"(limit {r.limit_n * 1000:.1f} mN = {100 * r.limit_n / r.full_scale_n:g} % of "
                f"{r.full_scale_n:.3f} N)")
    if r.curvature_counts_per_n2 is not None and r.bow_n is not None:
        rows.append(f"curvature {r.curvature_counts_per_n2:+.3g} counts/N^2 (bow {r.bow_n * 1000:.2f} mN)")
    rows.append(f"raw range seen {r.raw_min}..{r.raw_max}")
    for w in r.warnings:
        rows.append(f"warning: {w}")
    for p in r.problems:
        rows.append(f"REJECTED: {p}")
    return "\n".join(rows)


def _mass(kg: float) -> str:
    return f"{kg * 1000:g} g" if kg < 1 else f"{kg:g} kg"
