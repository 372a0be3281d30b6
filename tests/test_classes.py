"""The taxonomy file and how foreign class names map onto it."""

from __future__ import annotations

import pytest

from harvest.classes import TaxonomyError, load_taxonomy, parse_class_map


@pytest.fixture(scope="module")
def taxonomy():
    return load_taxonomy()


def test_default_taxonomy_has_the_six_classes_in_order_with_protection(taxonomy):
    assert taxonomy.names == ["boat", "ship", "buoy", "swimmer", "drowning_person", "garbage"]
    assert [taxonomy.name(i) for i in taxonomy.protected_ids] == ["swimmer", "drowning_person"]
    assert all(c.colour.startswith("#") for c in taxonomy.classes)


@pytest.mark.parametrize(
    ("name", "expected"),
    [("drowning person", "drowning_person"), ("Drowning-Person", "drowning_person"),
     ("person in water", "swimmer"), ("SWIMMER", "swimmer"), ("life buoy", "buoy"), ("trash", "garbage")],
)
def test_aliases_resolve_ignoring_case_spaces_and_separators(taxonomy, name, expected):
    assert taxonomy.name(taxonomy.resolve(name)) == expected


def test_unknown_names_are_listed_together_with_the_fix(taxonomy):
    with pytest.raises(TaxonomyError) as err:
        taxonomy.map_names(["swimmer", "jetski", "life_saving_appliances"])
    text = str(err.value)
    assert "'jetski'" in text and "'life_saving_appliances'" in text and "--class-map" in text
    mapping = taxonomy.map_names(
        ["swimmer", "jetski", "life_saving_appliances"],
        parse_class_map("jetski=boat, life_saving_appliances=buoy"),
    )
    assert mapping == {"swimmer": 3, "jetski": 0, "life_saving_appliances": 2}


@pytest.mark.parametrize("bad", ["jetski", "=boat", "jetski="])
def test_malformed_class_map_is_refused(bad):
    with pytest.raises(TaxonomyError, match="source=target"):
        parse_class_map(bad)


def test_bad_classes_files_name_the_file(tmp_path):
    missing = tmp_path / "none.yaml"
    with pytest.raises(TaxonomyError, match="none.yaml"):
        load_taxonomy(missing)
    broken = tmp_path / "broken.yaml"
    broken.write_text("classes: [a, {name: }]\n")
    with pytest.raises(TaxonomyError, match="broken.yaml: class 1 has no name"):
        load_taxonomy(broken)
    clash = tmp_path / "clash.yaml"
    clash.write_text("classes:\n  - {name: boat, aliases: [vessel]}\n  - {name: ship, aliases: [Vessel]}\n")
    with pytest.raises(TaxonomyError, match="'Vessel' is given to both 'boat' and 'ship'"):
        load_taxonomy(clash)
    with pytest.raises(TaxonomyError, match="outside 0..5"):
        load_taxonomy().name(6)
