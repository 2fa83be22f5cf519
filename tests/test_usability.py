"""What a new user runs into: messages, shortened scenarios, summaries, the command line."""

from __future__ import annotations

import pytest

from regionform.cli import main


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, message", [
    ('[simualtion]\nstop_time = 1\n',
     "unknown section [simualtion]; did you mean [simulation]?"),
    ('[[evnts]]\ntime = 1\n', "unknown section [[evnts]]; did you mean [[events]]?"),
    ('[robotz]\ncount = 3\n', "unknown section [robotz]; did you mean [robots]?"),
    ('nmae = "x"\n', "nmae: unknown key; did you mean 'name'?"),
])
def test_a_misspelled_section_is_named_as_a_section(tmp_path, capsys, text, message):
    path = _write(tmp_path, "bad.toml", text)
    assert main(["run", str(path), "--backend", "engine"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path}: {message}" in err and "document." not in err


def test_a_misspelled_sweep_section_is_named_as_a_section(tmp_path, capsys):
    path = _write(tmp_path, "sweep.toml", 'base = "ring"\n[gird]\n"controller.kp" = [1.0, 2.0]\n')
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "unknown section [gird]; did you mean [grid]?" in capsys.readouterr().err
