"""The repository's virtual environment (.venv, which the README's test command makes): a
tool that needs its packages runs itself again there when started with another Python, so
`tools/reproduce` works as the README writes it."""
import os
import sys
from pathlib import Path

VENV = Path(__file__).resolve().parent.parent / ".venv"


def enter():
    """Re-executes this script with .venv's Python unless it is already the one running
    (a venv's Python links to its base, so the test is sys.prefix, not the executable)."""
    python = VENV / "bin" / "python"
    if python.exists() and Path(sys.prefix).resolve() != VENV.resolve():
        os.execv(str(python), [str(python), *sys.argv])
