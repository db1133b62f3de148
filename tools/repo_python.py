"""The repository's virtual environment (.venv, which the README's test command makes): a
tool that needs its packages runs itself again there when started with a Python that lacks
them, so `tools/reproduce` works as the README writes it."""
import importlib.util
import os
import sys
from pathlib import Path

VENV = Path(__file__).resolve().parent.parent / ".venv"


def enter(*needs: str):
    """Re-executes this script with .venv's Python unless the one running has every module
    in `needs` (one chosen on purpose, as `tools/gpu-check PYTHON` does, is kept) or is
    .venv's already (a venv's Python links to its base, so the test is sys.prefix)."""
    if all(importlib.util.find_spec(m) is not None for m in needs):
        return
    python = VENV / "bin" / "python"
    if python.exists() and Path(sys.prefix).resolve() != VENV.resolve():
        os.execv(str(python), [str(python), *sys.argv])
