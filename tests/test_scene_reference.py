"""The scene reference of docs/scenes.md, generated from the loader's reads (simtest/scenario/reference.py)."""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path

import pytest

from simtest.config import Read, recording
from simtest.scenario import load_scene
from simtest.scenario import reference as ref


@pytest.fixture(scope="module")
def generated() -> tuple[list[ref.Section], str]:
    sections = ref.build(ref.all_reads())
    return sections, ref.render(sections)


def _committed() -> str:
    doc = ref.DOC.read_text()
    return doc.split(ref.BEGIN, 1)[1].split(ref.END, 1)[0].lstrip("\n")


def test_committed_section_is_current(generated):
    assert _committed() == generated[1], "docs/scenes.md is stale: python -m simtest.scenario.reference --write"


def _used_keys(data: dict, path: str = "") -> set[tuple[str, str]]:
    """(normalised table path, key) of every key of a parsed scene file."""
    out = set()
    for key, value in data.items():
        out.add((path, key))
        sub = f"{path}.{key}" if path else key
        if isinstance(value, dict):
            out |= _used_keys(value, sub)
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for v in value:
                out |= _used_keys(v, f"{sub}[]")
    return out


def test_every_key_of_the_shipped_scenes_is_in_the_reference(generated):
    sections = {s.path: s for s in generated[0]}
    committed = _committed()
    missing = []
    for f in ref.shipped_scenes():
        for path, key in _used_keys(tomllib.loads(f.read_text())):
            shown = ref.FREE_KEYS.get(path, key)
            if path not in sections or shown not in sections[path].keys:
                missing.append(f"{f.name}: [{path}] {key}")
            elif f"| `{shown}` |" not in committed.split(f"### {ref.heading(path)}\n", 1)[-1].split("\n### ")[0]:
                missing.append(f"{f.name}: [{path}] {key} (not on the page)")
    assert not missing, missing


def test_rows_carry_the_readers_types_units_defaults_and_bounds(generated):
    sections = {s.path: s for s in generated[0]}
    count = sections["frames"].keys["count"]
    assert count.types == ["integer"] and count.defaults == ["required"] and count.bounds == [">= 1", "<= 100000"]
    period = sections["frames"].keys["period_s"]
    assert ref.unit_of(period.key) == "s" and period.bounds[0] == "> 0"
    cell = sections["solver"].keys["scatterer_cell_m"]
    assert cell.defaults == ["0.2"] and ">= 0.001" in cell.bounds and ref.unit_of(cell.key) == "m"
    model = sections["solver"].keys["diffuse_model"]
    assert model.bounds == ["one of `rays`, `scatterers`"]
    assert sorted(sections["objects[]"].keys["size_m"].types) == ["2 numbers", "3 numbers"]
    assert sections["objects[]"].keys["rcs_m2"].tags == {"point"}      # only a point target reads it
    assert sections["objects[]"].keys["scale"].tags == {"mesh"}        # reached only by the mesh sample
    assert sections["include[]"].keys["crop_xy_m"].defaults == ["optional"]  # read only when given
    assert "screen_width" in sections["traffic.config"].keys          # reached only by the traffic sample
    assert ref.unit_of("speeds_mps") == "m/s" and ref.unit_of("hfov_deg") == "deg" and ref.unit_of("rate_hz") == "Hz"
    assert ref.unit_of("snr_db") == "dB" and ref.unit_of("count") == ""


def test_a_key_the_loader_starts_reading_changes_the_reference(generated, monkeypatch):
    from simtest.scenario import loader

    real = loader._read_object

    def reads_one_more(t, *a, **kw):
        t.float("sparkle", 0.5, min=0.0, max=1.0)
        return real(t, *a, **kw)

    monkeypatch.setattr(loader, "_read_object", reads_one_more)
    sections = ref.build(ref.record_scenes([ref.SCENES / "corner_reflector.toml"]))
    row = {s.path: s for s in sections}["objects[]"].keys["sparkle"]
    assert row.defaults == ["0.5"] and row.bounds == [">= 0", "<= 1"]
    assert "`sparkle`" in ref.render(sections) and "`sparkle`" not in generated[1]


def test_recording_leaves_loading_unchanged():
    path = ref.SCENES / "urban_crossing.toml"
    seen: list[Read] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = load_scene(path)
        with recording(seen.append):
            recorded = load_scene(path)
        after = load_scene(path)
    assert repr(recorded) == repr(plain) == repr(after) and recorded.sha256 == plain.sha256 and seen
    assert {r.reader for r in seen} >= {"float", "int", "str", "name", "vec", "table", "tables", "raw", "has"}


def test_check_and_write(tmp_path: Path, capsys, generated):
    doc = tmp_path / "scenes.md"
    doc.write_text(f"# Scene files\n\ntext\n\n{ref.BEGIN}\n## Reference (generated)\nstale-row\n{ref.END}\n\nafter\n")
    assert ref.main(["--check", "--doc", str(doc)]) == 1
    assert ref.main(["--write", "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith("# Scene files\n\ntext\n\n") and text.endswith(f"{ref.END}\n\nafter\n")
    assert generated[1] in text and "stale-row" not in text
    assert ref.main(["--check", "--doc", str(doc)]) == 0
    doc.write_text("# no markers\n")
    capsys.readouterr()
    assert ref.main(["--check", "--doc", str(doc)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
