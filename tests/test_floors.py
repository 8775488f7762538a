"""The floors: the import contract of pyproject.toml holds, and the packages'
import graph has no cycle.

``lint-imports`` and grimp read packages from the installed layout (one
``teapluck`` folder holding every subpackage); an editable install maps the
subpackages from the checkout's top-level folders instead, so the test lays
the tree out as a regular install would, from pyproject's package-dir.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("grimp", reason="import-linter (the [test] extra) is not installed")

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("vocab", "drivers", "vision", "runtime", "replays", "study", "rig")


@pytest.fixture(scope="module")
def layout(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sources as a regular install lays them out."""
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    out = tmp_path_factory.mktemp("layout")
    for pkg in setup["packages"]:
        parts = pkg.split(".")
        for i in range(len(parts), 0, -1):
            if ".".join(parts[:i]) in setup["package-dir"]:
                src = ROOT.joinpath(setup["package-dir"][".".join(parts[:i])], *parts[i:])
                break
        dst = out.joinpath(*parts)
        dst.mkdir(parents=True, exist_ok=True)
        for f in src.glob("*.py"):
            shutil.copy(f, dst / f.name)
    return out


def test_import_contract_is_kept(layout: Path) -> None:
    exe = Path(sys.executable).with_name("lint-imports")
    if not exe.exists():
        pytest.skip("lint-imports (import-linter, the [test] extra) is not installed")
    p = subprocess.run([str(exe), "--no-cache", str(ROOT / "pyproject.toml")], cwd=layout,
                       env={"PYTHONPATH": str(layout), "PATH": "/usr/bin:/bin"},
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert "0 broken" in p.stdout


EDGES = """
import json, grimp
g = grimp.build_graph("teapluck", cache_dir=None)
names = json.loads(input())
print(json.dumps({a: [b for b in names if b != a and g.direct_import_exists(importer=a, imported=b, as_packages=True)]
                  for a in names}))
"""


def test_package_graph_has_no_cycle(layout: Path) -> None:
    names = [f"teapluck.{p}" for p in PACKAGES]
    p = subprocess.run([sys.executable, "-c", EDGES], cwd=layout, env={"PYTHONPATH": str(layout)},
                       input=json.dumps(names), capture_output=True, text=True, timeout=300, check=True)
    deps = {a: set(b) for a, b in json.loads(p.stdout).items()}
    assert deps["teapluck.vocab"] == set()
    order: list[str] = []  # a topological order exists: no cycle, however long
    while deps:
        free = sorted(a for a, d in deps.items() if d <= set(order))
        assert free, f"a cycle among {sorted(deps)}: {deps}"
        order += free
        for a in free:
            del deps[a]
    assert order[0] == "teapluck.vocab" and set(order[-2:]) == {"teapluck.study", "teapluck.rig"}
