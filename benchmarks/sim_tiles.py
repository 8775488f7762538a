"""What a vision model does for the finger: simulated plucking on real tiles.

Runs ``teapluck-run --sim --scene DATASET`` for several seeds with each given
vision model and tallies, per model, the attempts by outcome, the share of
attempts whose jaws closed on a shoot (the rest fault with "closed on
nothing": the target's picking point was not on a shoot's stem), and how
often the camera's after-pluck check agreed with the simulated truth, and
which runs ended before their attempts (for example no target left in view:
the simulated world moves to the next tile only when few shoots are left).

    python benchmarks/sim_tiles.py [--models default,linear] [--seeds 1-6] [--plucks 20]
                                   [--dataset ../shared/data/tea_shoot] [--set KEY=VALUE ...]

Each run is a subprocess writing its log to a temporary folder; the
figures come from the log's run summary, so the script reads what a user's
log says. Needs the dataset; prints one table.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[1]


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = (int(v) for v in text.split("-"))
        return list(range(lo, hi + 1))
    return [int(v) for v in text.split(",")]


def read_run(log: Path) -> tuple[list[dict], dict]:
    """(the machine's attempts, the run summary) of a log."""
    attempts, summary = [], None
    with log.open("rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(topics=["/machine/attempt", "/run/summary"]):
            if ch.topic == "/run/summary":
                summary = json.loads(msg.data)
            else:
                attempts.append(json.loads(msg.data))
    if summary is None:
        raise SystemExit(f"{log}: no run summary")
    return attempts, summary


def run_one(model: str, seed: int, plucks: int, dataset: str, where: Path, settings: tuple[str, ...] = ()
            ) -> tuple[list[dict], dict]:
    log = where / f"{model.replace('/', '_')}-{seed}.mcap"
    cmd = [sys.executable, "-m", "teapluck.runtime.cli", "--sim", "--scene", dataset, "--plucks", str(plucks),
           "--seed", str(seed), "--log", str(log), "--overwrite", "--quiet", "--set", f"vision.model={model}"]
    if model not in ("default", "linear", "auto"):
        cmd[-1] = "vision.model=file"
        cmd += ["--set", f"vision.model_file={model}"]
    for kv in settings:
        cmd += ["--set", kv]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {p.returncode}: {p.stderr.strip()[-400:]}")
    return read_run(log)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default="default,linear", help="comma-separated: default, linear or .onnx/.npz files")
    ap.add_argument("--seeds", default="1-6", help="seeds, e.g. 1-6 or 1,4,9")
    ap.add_argument("--plucks", type=int, default=20, help="attempts per run")
    ap.add_argument("--dataset", default=str(ROOT.parent / "shared" / "data" / "tea_shoot"))
    ap.add_argument("--keep", help="keep the logs in this folder (default: a temporary one)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a configuration setting for every run (repeatable), as teapluck-run --set")
    a = ap.parse_args()
    if not Path(a.dataset).is_dir():
        raise SystemExit(f"{a.dataset}: no such dataset folder")
    print(f"{'model':<28} {'attempts':>8} {'on shoot':>9} {'success':>8} {'incompl.':>8} {'fault':>6} "
          f"{'camera verdict':>14}  runs ended early")
    with tempfile.TemporaryDirectory() as scratch:
        tmp = a.keep or scratch
        Path(tmp).mkdir(parents=True, exist_ok=True)
        for model in a.models.split(","):
            counts: Counter = Counter()
            closed_empty = agree = verified = 0
            early: Counter = Counter()
            for seed in _seeds(a.seeds):
                attempts, summary = run_one(model, seed, a.plucks, a.dataset, Path(tmp), tuple(a.set))
                counts.update(t["outcome"] for t in attempts)
                if not str(summary.get("exit_reason", "")).startswith("completed"):
                    early[summary.get("exit_reason", "?")] += 1
                closed_empty += sum(1 for t in attempts if "closed on nothing" in t.get("detail", ""))
                # the world's history has one entry per attempt that had a shoot at the finger
                engaged = [t["outcome"] for t in attempts
                           if "closed on nothing" not in t.get("detail", "") and t["outcome"] != "no_target"]
                pairs = [(x, y) for x, y in zip(engaged, summary.get("true_outcomes", []))
                         if x in ("success", "incomplete")]
                verified += len(pairs)
                agree += sum(1 for x, y in pairs if x == y)
            n = sum(counts.values())
            on = n - closed_empty - counts["no_target"]
            print(f"{Path(model).name:<28} {n:>8} {on / max(n, 1):>9.2f} {counts['success'] / max(n, 1):>8.2f} "
                  f"{counts['incomplete'] / max(n, 1):>8.2f} {counts['fault'] / max(n, 1):>6.2f} "
                  f"{(f'{agree}/{verified}' if verified else '-'):>14}  "
                  + (", ".join(f"{n} x {why}" for why, n in sorted(early.items())) or "none"))


if __name__ == "__main__":
    main()
