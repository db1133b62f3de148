"""tools/repo_python: a tool started with another Python runs itself again in .venv."""
import subprocess
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1]


def test_a_tool_started_outside_the_venv_runs_in_it(tmp_path):
    venv = TOOLS.parent / ".venv"
    assert Path(sys.prefix).resolve() == venv.resolve(), "the suite runs in .venv (tools/test)"

    def prefix_of_a_tool_needing(module: str) -> Path:
        tool = tmp_path / "tool"
        tool.write_text(f"import sys\nsys.path.insert(0, {str(TOOLS)!r})\nimport repo_python\n"
                        f"repo_python.enter({module!r})\nprint(sys.prefix)\n")
        # The venv's base interpreter: the Python a shebang's `env python3` may well find.
        run = subprocess.run([sys._base_executable, str(tool)], capture_output=True, text=True, check=True)
        return Path(run.stdout.strip()).resolve()

    # The bindings are built into .venv alone (tools/test): a tool needing them moves there.
    assert prefix_of_a_tool_needing("swarmpilot_sitl") == venv.resolve()
    # A Python that has what the tool needs is the one it runs on (gpu-check picks its own).
    assert prefix_of_a_tool_needing("json") != venv.resolve()
