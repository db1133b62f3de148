"""docs/benchmarks.md sections: a tool replaces its own and leaves the others."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchdoc import HEADER, replace_section  # noqa: E402


def test_a_section_is_replaced_in_place_and_the_others_kept(tmp_path):
    doc = tmp_path / "benchmarks.md"
    replace_section(doc, "Simulator", "## Simulator: steps\n\nold sim\n")
    replace_section(doc, "Trainer", "## Trainer: samples\n\nold trainer\n")
    replace_section(doc, "Daemon latency", "## Daemon latency\n\nold daemon\n")
    text = replace_section(doc, "Trainer", "## Trainer: samples\n\nnew trainer\nsecond line\n")
    assert text.startswith(HEADER)
    assert "old trainer" not in text and "new trainer\nsecond line" in text
    assert text.index("## Simulator") < text.index("## Trainer") < text.index("## Daemon latency")
    assert "old sim" in text and "old daemon" in text
    # The last section too, and replacing twice is idempotent.
    once = replace_section(doc, "Daemon latency", "## Daemon latency\n\nnew daemon\n")
    assert replace_section(doc, "Daemon latency", "## Daemon latency\n\nnew daemon\n") == once
    assert once.endswith("new daemon\n") and "old daemon" not in once
