"""--save on a disk that fills up part-way: exit 1 and one line saying so,
with Rerun's own writer (the default) and with --direct-io. The child runs
with a file-size limit (RLIMIT_FSIZE; SIGXFSZ ignored, so a write past it
fails with EFBIG as a full disk fails with ENOSPC)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "sim_png.mcap"
CHILD = ("import resource, signal, sys\n"
         "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
         "resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))\n"
         "from teapluck.replays.cli import main\n"
         "sys.exit(main(sys.argv[1:]))\n")


@pytest.mark.parametrize("extra", [[], ["--direct-io"]], ids=["rerun-writer", "direct-io"])
def test_a_save_that_cannot_be_written_fails_with_one_line(tmp_path: Path, extra: list[str]) -> None:
    out = tmp_path / "x.rrd"
    p = subprocess.run([sys.executable, "-c", CHILD, *extra, "--quiet", "--save", str(out), str(GOLDEN)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 1, (p.returncode, p.stderr)
    ours = [line for line in p.stderr.splitlines() if line.startswith("teapluck-replay:")]
    assert len(ours) == 1 and f"--save {out}: could not write" in ours[0], p.stderr
    assert "Traceback" not in p.stderr and "saved" not in p.stdout


def test_the_same_save_with_room_is_complete(tmp_path: Path) -> None:
    out = tmp_path / "x.rrd"
    p = subprocess.run([sys.executable, "-m", "teapluck.replays.cli", "--quiet", "--save", str(out), str(GOLDEN)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert out.stat().st_size > 100_000  # so the limit above does cut the file short
