"""tools/repo_python: a tool started with another Python runs itself again in .venv."""
import subprocess
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1]


def test_a_tool_started_outside_the_venv_runs_in_it(tmp_path):
    venv = TOOLS.parent / ".venv"
    assert Path(sys.prefix).resolve() == venv.resolve(), "the suite runs in .venv (tools/test)"
    tool = tmp_path / "tool"
    tool.write_text(f"import sys\nsys.path.insert(0, {str(TOOLS)!r})\nimport repo_python\n"
                    "repo_python.enter()\nprint(sys.prefix)\n")
    # The venv's base interpreter: the Python a shebang's `env python3` may well find.
    outside = subprocess.run([sys._base_executable, str(tool), "--an", "argument"], capture_output=True,
                             text=True, check=True)
    assert Path(outside.stdout.strip()).resolve() == venv.resolve()
