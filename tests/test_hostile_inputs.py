"""Hostile inputs that used to get through: each is one ``error:`` line (exit 2, no traceback) naming the file,
the key and the fix, or, for a legal oddity, one ``warning:`` line.

Campaign files (a base scene that is no scene, repeated base names, a split seed no sequence has), scene files
(a zero scatterer cell, a solver that traces nothing, a pedestrian given a material), mmEMP's released layout
(a damaged ``.mat``), maps of absurd values, points of another store, and stores with stray or damaged parts
that ``simtest verify`` must list.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from simtest.cli import main as simtest_main

ROOT = Path(__file__).resolve().parents[1]
CORNER = ROOT / "scenes" / "corner_reflector.toml"


def one_error(main, argv: list[str], capsys) -> str:
    """``main(argv)`` exits 2 with exactly one ``error:`` line on stderr (and no traceback)."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


# -- campaigns ------------------------------------------------------------------------------------------------

def _campaign(tmp_path: Path, bases: str, body: str = "") -> Path:
    p = tmp_path / "c.toml"
    p.write_text(f'[campaign]\nname = "t"\nseed = 5\nframes = 1\n\n{bases}\n{body}\n')
    return p


@pytest.mark.parametrize("content, needle", [
    ("root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1::/usr/sbin:/usr/sbin/nologin\n", "invalid TOML"),
    ("# Notes\n\nSome *Markdown* text, not a scene.\n", "invalid TOML"),
    ('[campaign]\nname = "other"\n', "is not a scene file: it has no [scene], [frames] or [radar] table"),
    (b"\xff\xfe\x00binary", "not UTF-8"),
])
def test_a_base_scene_that_is_not_a_scene_file_is_one_line(tmp_path, capsys, content, needle):
    base = tmp_path / "base.md"
    base.write_bytes(content if isinstance(content, bytes) else content.encode())
    camp = _campaign(tmp_path, f'[[base]]\nscene = "{base.name}"\n', "[grid]\nseed = [1, 2]")
    for extra in (["--dry-run"], ["--workers", "1", "-q"]):
        err = one_error(simtest_main, ["campaign", str(camp), "-o", str(tmp_path / "o"), *extra], capsys)
        assert f"{camp}: [base[0].scene]" in err and needle in err and "give a scene file" in err, err
    assert not (tmp_path / "o").exists()  # refused before anything is written


@pytest.mark.parametrize("bases", [
    f'[[base]]\nscene = "{CORNER}"\nname = "a"\n\n[[base]]\nscene = "{CORNER}"\nname = "a"\n',
    f'[[base]]\nscene = "{CORNER}"\n\n[[base]]\nscene = "{CORNER}"\n',  # both named after the file
])
def test_two_bases_of_one_name_are_one_line(tmp_path, capsys, bases):
    camp = _campaign(tmp_path, bases)
    err = one_error(simtest_main, ["campaign", str(camp), "-o", str(tmp_path / "o"), "--dry-run"], capsys)
    assert "[base[1].name]" in err and "is used twice" in err, err


def test_a_split_seed_no_sequence_has_is_refused_naming_split_and_seed(tmp_path, capsys):
    bases = f'[[base]]\nscene = "{CORNER}"\nname = "corner"\n'
    camp = _campaign(tmp_path, bases, '[grid]\nseed = [1, 2]\n\n[split]\nby = "seed"\nvalidation = [2]\ntest = [5]')
    err = one_error(simtest_main, ["campaign", str(camp), "-o", str(tmp_path / "o"), "--dry-run"], capsys)
    assert "[split.test] seed 5 is the seed of no sequence (seeds: 1, 2;" in err, err
    # the seeds the grid has are accepted, and split as asked
    camp.write_text(camp.read_text().replace("test = [5]", "test = [1]"))
    assert simtest_main(["campaign", str(camp), "-o", str(tmp_path / "o"), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert sorted(line.split()[1] for line in out) == ["test", "validation"]
