"""core/ is pure: no Qt, no pyqtgraph, no app (import-linter contract in pyproject.toml)."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_import_contract_holds():
    exe = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(exe), "--config", str(REPO / "pyproject.toml")], cwd=REPO, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "core is pure" in proc.stdout


def test_core_does_not_load_qt():
    code = "import sys, core.cli, core.estimation, core.dlt; sys.exit(any(m.startswith(('PySide6','pyqtgraph')) for m in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0
