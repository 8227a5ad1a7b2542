"""``python -m study COMMAND`` imports that command's pipeline only; ``--help`` and a typo import none."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from study.__main__ import COMMANDS, build_parser, command_of

REPO = Path(__file__).resolve().parents[2]

PROBE = """
import json, sys
from study.__main__ import build_parser
only = sys.argv[1] if len(sys.argv) > 1 else None
build_parser(only=only)
print(json.dumps(sorted(m for m in sys.modules if m.startswith(("study.", "softsmc", "matplotlib", "rerun")))))
"""


def _imported(*only: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", PROBE, *only], cwd=REPO, capture_output=True, text=True, check=True,
                         timeout=120).stdout
    return set(json.loads(out))


def test_the_command_is_the_first_word_that_is_not_an_option():
    assert command_of(["simulate", "--out", "x"]) == "simulate"
    assert command_of(["-h"]) == "" and command_of([]) == "" and command_of(["simulat"]) == ""
    assert command_of(["--help", "montecarlo", "--draws", "3"]) == "montecarlo"


def test_one_command_imports_its_own_pipeline_and_none_of_the_others():
    mods = _imported("settings")
    assert COMMANDS["settings"][0] in mods
    for name in ("simulate", "experiment", "montecarlo", "explain"):
        assert COMMANDS[name][0] not in mods, name
    assert not any(m.startswith("study.experiment.rig") for m in mods)
    assert _imported("").isdisjoint(module for module, _ in COMMANDS.values())  # top-level help: none


def test_every_command_is_still_listed_and_a_typo_is_argparses_refusal(capsys):
    parser = build_parser(only="")
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["simulat"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'simulat'" in err and all(f"'{name}'" in err for name in COMMANDS)
    args = build_parser(only="simulate").parse_args(["simulate", "--quiet"])
    assert args.command == "simulate" and callable(args._run)
