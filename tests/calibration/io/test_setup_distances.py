"""Known distances in the cell setup: ``[[distances]]`` between two parallel plates."""

from __future__ import annotations

from pathlib import Path

import pytest

from calibration.errors import SetupError
from calibration.io.setup import KnownDistance, load_setup
from tests.support.io_helpers import SETUP, check_error, line_of, replace_line, write

# The two-plate setup with a step gauge beside it: two upward plates 0.15 m
# apart, the upper one 0.22 m along x from the lower. Every line is unique.
GAUGE = (
    SETUP
    + """
[[planes]]
name = "gauge_low"
point = [0.20, 0.40, 0.05]
normal = [0.0, 0.0, 1.0]
size = [0.10, 0.10]
estimate = true

[[planes]]
name = " gauge_high"
point = [0.42, 0.40, 0.20]
normal = [0.0, 0.0002, 2.0]
size = [0.10, 0.12]
estimate = true

[[distances]]
plates = ["gauge_low", "gauge_high"]
distance = 0.15
std = 2e-6
"""
)


def test_a_known_distance_loads_with_plate_indices(tmp_path: Path) -> None:
    setup = load_setup(write(tmp_path, GAUGE))
    assert setup.plate_names == ("plate0", "plate1", "gauge_low", "gauge_high")
    assert setup.distances == (KnownDistance(first=2, second=3, distance=0.15, std=2e-6),)


def test_a_setup_without_distances_has_none(tmp_path: Path) -> None:
    assert load_setup(write(tmp_path, SETUP)).distances == ()


def test_several_distances_load_in_file_order(tmp_path: Path) -> None:
    # a second plate 0.2 m above plate0 (0.1756 m along its tilted normal)
    top = 'name = "top"\npoint = [0.0, -0.45, 0.30]\nnormal = [0.0, -0.479, 0.878]\n'
    text = GAUGE.replace("estimate = false\n", f"estimate = false\n\n[[planes]]\n{top}", 1)
    text += '\n[[distances]]\nplates = ["plate0", "top"]\ndistance = 0.1756\nstd = 1e-5\n'
    setup = load_setup(write(tmp_path, text))
    assert setup.plate_names[:2] == ("plate0", "top")
    assert [(d.first, d.second) for d in setup.distances] == [(3, 4), (0, 1)]
    assert (setup.distances[1].distance, setup.distances[1].std) == (0.1756, 1e-5)


# Each case: the line to replace, its replacement, the problem fragment and
# the line (by its text) the error must point at.
CASES = {
    "unknown plate": (
        'plates = ["gauge_low", "gauge_high"]',
        'plates = ["gauge_low", "gauge_top"]',
        "distances[0].plates names 'gauge_top', not a plate of this setup (plates: plate0,",
        'plates = ["gauge_low", "gauge_top"]',
    ),
    "same plate twice": (
        'plates = ["gauge_low", "gauge_high"]',
        'plates = ["gauge_low", " gauge_low "]',
        "distances[0].plates names 'gauge_low' twice",
        'plates = ["gauge_low", " gauge_low "]',
    ),
    "one plate": (
        'plates = ["gauge_low", "gauge_high"]',
        'plates = ["gauge_low"]',
        "distances[0].plates must be a list of two plate names",
        'plates = ["gauge_low"]',
    ),
    "not parallel": (
        "normal = [0.0, 0.0002, 2.0]",
        "normal = [0.0, 0.003, 1.0]",
        "plates 'gauge_low' and 'gauge_high' are not parallel, their normals are 0.003 rad apart",
        'plates = ["gauge_low", "gauge_high"]',
    ),
    "facing each other": (
        "normal = [0.0, 0.0002, 2.0]",
        "normal = [0.0, 0.0, -1.0]",
        "normals are 3.14 rad apart (at most 0.001; both must point the same way)",
        'plates = ["gauge_low", "gauge_high"]',
    ),
    "zero distance": (
        "distance = 0.15",
        "distance = 0.0",
        "distances[0].distance must be in (0, 5] m, got 0",
        "distance = 0.0",
    ),
    "negative distance": (
        "distance = 0.15",
        "distance = -0.15",
        "distances[0].distance must be in (0, 5] m, got -0.15",
        "distance = -0.15",
    ),
    "millimetres": (
        "distance = 0.15",
        "distance = 150",
        "must be in (0, 5] m, got 150 (metres;",
        "distance = 150",
    ),
    "zero std": (
        "std = 2e-6",
        "std = 0",
        "distances[0].std must be positive [m], got 0",
        "std = 0",
    ),
    "negative std": (
        "std = 2e-6",
        "std = -1e-6",
        "std must be positive [m], got -1e-06",
        "std = -1e-6",
    ),
    "std not a number": (
        "std = 2e-6",
        'std = "2 um"',
        "distances[0].std must be a number",
        'std = "2 um"',
    ),
    "unknown key": (
        "std = 2e-6",
        "std = 2e-6\nunit = 'm'",
        "unknown key 'unit' in distances[0] (allowed: distance, plates, std)",
        "unit = 'm'",
    ),
    "missing std": ("std = 2e-6", "", "distances[0] needs 'std'", "[[distances]]"),
    "the wrong order": (
        'plates = ["gauge_low", "gauge_high"]',
        'plates = ["gauge_high", "gauge_low"]',
        "the setup puts 'gauge_low' -0.1500 m above 'gauge_high' along their normal, but "
        "distance says 0.15 m",
        "distance = 0.15",
    ),
    "another artefact": (
        "distance = 0.15",
        "distance = 0.1",
        "the setup puts 'gauge_high' 0.1500 m above 'gauge_low'",
        "distance = 0.1",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_bad_distance_names_file_line_and_problem(tmp_path: Path, case: str) -> None:
    old, new, fragment, target = CASES[case]
    text = replace_line(GAUGE, old, new)
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, fragment, line_of(text, target))


def test_distances_that_are_not_an_array_of_tables(tmp_path: Path) -> None:
    text = "distances = 0.15\n" + SETUP
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, "[[distances]] must be an array of tables", 1)
    text = "distances = [0.15]\n" + SETUP
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, "distances[0] must be a table, got float", 1)


def test_the_distance_is_given_twice(tmp_path: Path) -> None:
    text = (
        GAUGE
        + '\n[[distances]]\nplates = ["gauge_high", "gauge_low"]\ndistance = 0.2\nstd = 1e-5\n'
    )
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    # the second entry is checked on its own first: the wrong order is found there
    assert "the setup puts 'gauge_low' -0.1500 m above" in info.value.problem
    text = (
        GAUGE
        + '\n[[distances]]\nplates = ["gauge_low", "gauge_high"]\ndistance = 0.151\nstd = 1e-5\n'
    )
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    lines = [i + 1 for i, each in enumerate(text.splitlines()) if each.startswith("plates = [")]
    check_error(
        info,
        path,
        "distances[1]: the distance between 'gauge_low' and 'gauge_high' is given twice",
        lines[1],
    )
