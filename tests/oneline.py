"""The project's rule for bad user input, checked one way by every CLI test: exit code 2, one
line on stderr, never a traceback."""

from __future__ import annotations

from typing import Any


def one_line_error(result: Any) -> str:
    """The single stderr line of a CliRunner `result` that must be a user error."""
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]
