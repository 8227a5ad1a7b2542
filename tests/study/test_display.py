"""``study.common.cli.display``: ``--quiet`` decided once per command silences every bar and phase line."""

from __future__ import annotations

from study.common import cli


def test_display_off_silences_phase_lines_and_bars_and_is_restored(capsys, monkeypatch):
    monkeypatch.setattr(cli, "_isatty", lambda stream: False)  # a log: phase lines, no bars
    cli.phase_lines("simulate")("first")
    assert capsys.readouterr().err.startswith("simulate [")
    with cli.display(False):
        cli.phase_lines("simulate")("second")
        with cli.display(True):                       # an inner block may turn it back on, for itself
            cli.phase_lines("inner")("third")
        cli.phase_lines("simulate")("fourth")
        monkeypatch.setattr(cli, "_isatty", lambda stream: True)
        assert cli.progress(range(3)).disable          # a terminal, but display is off
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("inner [") and lines[0].endswith("]: third")
    assert cli._showing is True and not cli.progress(range(3)).disable


def test_display_is_restored_when_the_block_fails(monkeypatch):
    try:
        with cli.display(False):
            raise RuntimeError("stop")
    except RuntimeError:
        pass
    assert cli._showing is True
