"""The shared vocabulary: it stands alone, and the project's errors and exit
codes come from it."""
from __future__ import annotations

import ast
import importlib
import signal
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

import teapluck
from teapluck.vocab import errors
from teapluck.vocab.exits import EXIT_FAIL, EXIT_OK, EXIT_USAGE, SIGNAL_EXIT, signal_exit
from teapluck.vocab.faults import FAULTS, HALT_ONLY

ROOT = Path(__file__).resolve().parents[2]
VOCAB = sorted((ROOT / "vocab").glob("*.py"))


@pytest.mark.parametrize("path", VOCAB, ids=lambda p: p.name)
def test_vocab_imports_nothing_else_of_teapluck(path: Path) -> None:
    for node in ast.walk(ast.parse(path.read_text())):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        for name in names:
            assert not name.startswith("teapluck") or name.startswith("teapluck.vocab"), \
                f"{path.name}:{node.lineno} imports {name}"


def test_vocab_loads_without_the_rest_of_the_project() -> None:
    code = ("import sys, teapluck.vocab.schemas, teapluck.vocab.commands, teapluck.vocab.source, "
            "teapluck.vocab.exits, teapluck.vocab.errors, teapluck.vocab.faults\n"
            "print(sorted({m.split('.')[1] for m in sys.modules if m.startswith('teapluck.')}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['vocab']"


def test_version_is_the_distribution_version() -> None:
    assert teapluck.__version__ == version("teapluck")


# every error class the project raises on purpose, and the family it belongs to
ERRORS = {
    "teapluck.runtime.config:ConfigError": errors.ConfigError,
    "teapluck.runtime.geometry:CalibrationError": errors.DataError,
    "teapluck.runtime.live:LiveError": errors.TeapluckError,
    "teapluck.runtime.recorder:RecorderError": errors.LogError,
    "teapluck.runtime.recorder:LogWriteError": errors.LogError,
    "teapluck.rig.link:RigError": errors.DeviceError,
    "teapluck.vocab.events:EventFormatError": errors.LogError,
    "teapluck.vocab.schemas:Invalid": errors.LogError,
    "teapluck.drivers.camera:CameraError": errors.DeviceError,
    "teapluck.drivers.protocol:ProtocolError": errors.LinkError,
    "teapluck.drivers.finger:FingerError": errors.DeviceError,
    "teapluck.drivers.finger:FingerConnectError": errors.LinkError,
    "teapluck.drivers.finger:FingerCommandError": errors.DeviceError,
    "teapluck.drivers.port_lock:PortInUse": errors.LinkError,
    "teapluck.drivers.guard:GuardError": errors.DeviceError,
    "teapluck.runtime.tiles:SceneError": errors.DataError,
    "teapluck.replays.check:ModelChanged": errors.LogError,
    "teapluck.replays.rrdfile:RrdWriteError": errors.LogError,
    "teapluck.replays.whatif:WhatIfError": errors.ConfigError,
    "teapluck.replays.viewer:ViewerError": errors.TeapluckError,
    "teapluck.vision.cli:CliError": errors.TeapluckError,
    "teapluck.vision.model:ModelFileError": errors.VisionModelError,
    "teapluck.vision.learned.model:LearnedModelError": errors.VisionModelError,
    "teapluck.vision.dataset:DatasetError": errors.DataError,
    "teapluck.vision.predict:PredictError": errors.DataError,
    "teapluck.vision.segment:ImageFormatError": errors.DataError,
}


@pytest.mark.parametrize("where", sorted(ERRORS))
def test_every_error_has_a_family(where: str) -> None:
    module, name = where.split(":")
    cls = getattr(importlib.import_module(module), name)
    assert issubclass(cls, ERRORS[where]) and issubclass(cls, errors.TeapluckError)


def test_errors_that_were_value_errors_still_are() -> None:
    # callers that caught ValueError keep working
    assert issubclass(errors.ConfigError, ValueError)
    from teapluck.drivers.protocol import ProtocolError
    from teapluck.vision.model import ModelFileError
    assert issubclass(ProtocolError, ValueError) and issubclass(ModelFileError, ValueError)


def test_exit_codes_and_signals() -> None:
    assert (EXIT_OK, EXIT_FAIL, EXIT_USAGE) == (0, 1, 2)
    assert SIGNAL_EXIT == {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGHUP: 129}
    assert all(signal_exit(s) == code for s, code in SIGNAL_EXIT.items())


def test_halt_only_faults_are_faults() -> None:
    assert set(HALT_ONLY) <= set(FAULTS) and len(set(FAULTS)) == len(FAULTS)


def _attempt(**kw):
    from teapluck.vocab.messages import Attempt
    from teapluck.vocab.targets import Target

    t = Target(box=(10, 20, 30, 40), area=900, centroid=(25.0, 40.0), picking_point=(25.5, 22.0), confidence=0.93)
    return Attempt(**{"seq": 12, "t_ns": 3_000, "attempt": 2, "outcome": "success", "target": t,
                      "detail": "separated", "frame_index": 7, "clamped_at_n": 4.0125, "peak_force_n": 5.25, "pull_mm": 1.5,
                      "retry": 1, **kw})


def test_an_attempt_is_logged_in_the_contracts_key_order_and_fits_its_schema() -> None:
    from teapluck.vocab import schemas

    fields = _attempt().log_fields()
    assert list(fields) == ["attempt", "target", "frame_index", "clamp_force_n", "peak_force_n",
                            "pull_mm", "retry", "detail", "outcome"]
    assert fields["target"] == {"box": [10, 20, 30, 40], "area": 900, "centroid": [25.0, 40.0],
                                "picking_point": [25.5, 22.0], "confidence": 0.93}
    schemas.validate("/machine/attempt", {"seq": 12, "t_ns": 3_000, **fields})
    # the measured force is clamped_at_n in code and clamp_force_n in the log (the contract)
    assert fields["clamp_force_n"] == 4.0125
    props = schemas.channel_schema("/machine/attempt")["properties"]
    assert "clamp_force_n" in props and "clamped_at_n" not in props
    # an attempt that found no target carries no force or travel fields
    none = _attempt(target=None, outcome="no_target", detail="nothing seen").log_fields()
    assert none == {"attempt": 2, "target": None, "detail": "nothing seen", "outcome": "no_target"}
    schemas.validate("/machine/attempt", {"seq": 12, "t_ns": 3_000, **none})
