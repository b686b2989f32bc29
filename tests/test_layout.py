"""Layouts as data: parsing, validation errors, BFS and the cell <-> world geometry."""

import re

import numpy as np
import pytest

from maze_mujoco.layout import (
    CELL_SIZE,
    LAYOUTS,
    check_action,
    load_layout,
    parse_layout,
    reward_terms,
    start_cell,
    text_map,
)


def test_seed_layout_is_the_tutorials_maze():
    layout = load_layout("seed")
    assert layout.shape == (5, 5)
    assert layout.start == (0, 0)
    assert layout.treasure == (4, 4)
    assert layout.traps == {(1, 1), (2, 3), (3, 2)}
    assert layout.optimal_moves == 8


@pytest.mark.parametrize(
    ("name", "optimal"),
    [("seed", 8), ("walls", 12), ("corridor", 15), ("tiny", 2), ("maze7", 12), ("maze9", 18)],
)
def test_bfs_optimal_moves(name, optimal):
    assert load_layout(name).optimal_moves == optimal


def test_optimal_actions_follow_a_shortest_path(layout_name):
    layout = load_layout(layout_name)
    cell, moves = layout.start, 0
    while cell != layout.treasure:
        actions = layout.optimal_actions(cell)
        assert actions, f"no optimal action from {cell}"
        cell = layout.move(cell, actions[0])
        moves += 1
    assert moves == layout.optimal_moves


def test_grid_moves_stay_in_place_at_edges_and_walls():
    layout = load_layout("walls")
    assert layout.move((0, 0), 0) == (0, 0)  # up off the grid
    assert layout.move((0, 0), 3) == (0, 0)  # left off the grid
    assert layout.move((0, 1), 1) == (0, 1)  # right into the wall at (0, 2)
    assert layout.move((0, 1), 2) == (1, 1)


def test_sources_name_text_and_file(tmp_path):
    text = "S.#\n..T\n"
    path = tmp_path / "mine.txt"
    path.write_text(text)
    from_text = load_layout(text)
    from_file = load_layout(str(path))
    assert from_text.grid == from_file.grid == ("S.#", "..T")
    assert from_file.name == "mine"
    assert load_layout(path).grid == from_text.grid
    assert load_layout("seed").name == "seed"
    assert load_layout(from_text) is from_text


def test_spaces_between_cells_are_ignored():
    assert parse_layout("S . .\n. . T").grid == ("S..", "..T")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("S..\n..\n..T", "row 2 has 2 cells, expected 3"),
        ("S..\n.Q.\n..T", "unknown character 'Q' at row 2, column 2"),
        ("...\n...\n..T", "0 'S' (start) cells, expected exactly 1"),
        ("SS.\n...\n..T", "2 'S' (start) cells, expected exactly 1"),
        ("S..\n...\n...", "0 'T' (treasure) cells, expected exactly 1"),
        ("S..\n...\nT.T", "2 'T' (treasure) cells"),
        ("S#.\n#..\n..T", "cannot be reached from the start"),
        ("SX.\nX..\n..T", "cannot be reached from the start"),
        ("ST", "1x2; rows and columns must each be between 2 and 32"),
        ("\n".join(["S" + "." * 32] + ["." * 33] * 2 + ["." * 32 + "T"]), "4x33"),
        ("", "empty"),
    ],
)
def test_each_layout_error_is_one_clear_value_error(text, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        parse_layout(text)


def test_file_errors_name_the_file(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("S..\n.?.\n..T\n")
    with pytest.raises(ValueError, match=re.escape(f"{path}: unknown character '?' at row 2")):
        load_layout(str(path))
    with pytest.raises(ValueError, match="neither a known name"):
        load_layout(str(tmp_path / "missing.txt"))
    with pytest.raises(ValueError, match="neither a known name"):
        load_layout("sede")


def test_large_layouts_are_supported():
    rows = ["S" + "." * 14] + ["." * 15] * 13 + ["." * 14 + "T"]
    layout = parse_layout("\n".join(rows))
    assert layout.shape == (15, 15)
    assert layout.optimal_moves == 28


def test_cell_world_round_trip_and_orientation(layout_name):
    layout = load_layout(layout_name)
    for r in range(layout.n_rows):
        for c in range(layout.n_cols):
            x, y = layout.cell_to_world((r, c))
            assert layout.world_to_cell(x, y) == (r, c)
            # anywhere inside the square maps to the same cell
            off = 0.49 * CELL_SIZE
            assert layout.world_to_cell(x + off, y - off) == (r, c)
    # row 0 is north (+y), column 0 is west (-x); the maze is centred on the origin
    (x0, y0), (x1, y1) = layout.cell_to_world((0, 0)), layout.cell_to_world(layout.shape)
    assert x0 < x1 and y0 > y1
    assert np.isclose(x0 + x1, CELL_SIZE) and np.isclose(y0 + y1, -CELL_SIZE)


def test_normalised_state_round_trips(layout_name):
    layout = load_layout(layout_name)
    for cell in layout.free_cells:
        obs = layout.normalise(cell)
        assert obs.dtype == np.float32 and np.all((obs >= 0) & (obs <= 1))
        assert layout.denormalise(obs) == cell


def test_reward_terms_add_up_to_the_tutorials_rewards():
    layout = load_layout("seed")
    assert sum(reward_terms(layout, (4, 4)).values()) == 10.0
    assert sum(reward_terms(layout, (1, 1)).values()) == -10.0
    assert sum(reward_terms(layout, (0, 1)).values()) == pytest.approx(-0.1)
    for cell in [(4, 4), (1, 1), (0, 1)]:
        assert layout.outcome(cell)[0] == pytest.approx(sum(reward_terms(layout, cell).values()))


@pytest.mark.parametrize("bad", [4, -1, 1.5, "up", [0, 1], np.array([[1]]), None])
def test_bad_actions_name_the_valid_range(bad):
    with pytest.raises(ValueError, match=r"0\.\.3"):
        check_action(bad)


@pytest.mark.parametrize("good", [0, 3, np.int64(2), np.array(1), np.array([2])])
def test_good_actions_are_ints(good):
    assert check_action(good) in range(4)


def test_start_cell_option():
    layout = load_layout("seed")
    assert start_cell(layout, None) == (0, 0)
    assert start_cell(layout, {"start_cell": (2, 2)}) == (2, 2)
    for bad in [(1, 1), (4, 4), (9, 9)]:
        with pytest.raises(ValueError, match="not a free cell"):
            start_cell(layout, {"start_cell": bad})
    with pytest.raises(ValueError, match="pair"):
        start_cell(layout, {"start_cell": 3})


def test_text_map_draws_robot_and_policy():
    layout = load_layout("tiny")
    assert text_map(layout, robot=(0, 1)) == "S R\n. T"
    assert text_map(layout, policy={(0, 0): 1, (0, 1): 2, (1, 0): 1}) == "→ ↓\n→ T"


def test_all_named_layouts_are_valid():
    for name in LAYOUTS:
        assert load_layout(name).optimal_moves > 0
