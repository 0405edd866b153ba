"""docs/cli.md lists every flag of every `gs2m` command (regenerate: python scripts/cli_reference.py)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gs2m.cli import build_parser

DOC = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


def test_every_flag_is_in_the_cli_reference() -> None:
    text = DOC.read_text()
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, command in sub.choices.items():
        section = text.split(f"## `gs2m {name}`")[1].split("\n## ")[0]
        for action in command._actions:
            for flag in action.option_strings:
                assert flag in section, f"gs2m {name} {flag} is missing from docs/cli.md: run scripts/cli_reference.py"
