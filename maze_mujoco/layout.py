"""Maze layouts as data: parsing, validation, grid moves, BFS and cell <-> world geometry.

A layout is a text map, one character per cell::

    S . . . .        S start      T treasure     X trap
    . X . . .        # wall       . free
    . . . X .
    . . X . .        Spaces between characters are allowed and ignored.
    . . . . T

Cells are ``(row, col)`` with row 0 at the top. In the world the maze is centred on the origin,
``x`` grows with the column (east) and ``y`` shrinks with the row (row 0 is north), so a top-down
picture reads like the text map. Every other module converts with :meth:`Layout.cell_to_world`
and :meth:`Layout.world_to_cell`; the formula lives only here.
"""

from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

Cell = tuple[int, int]

CELL_SIZE = 0.5
"""Edge length of one grid cell in metres."""

MIN_SIZE = 2
MAX_SIZE = 32
"""Layouts may have from MIN_SIZE to MAX_SIZE rows and columns."""

START, TREASURE, TRAP, WALL, FREE = "S", "T", "X", "#", "."
CHARS = START + TREASURE + TRAP + WALL + FREE

TREASURE_REWARD = 10.0
TRAP_REWARD = -10.0
MOVE_REWARD = -0.1
"""The tutorial's rewards: treasure and trap end the episode, every other move costs 0.1."""

MAX_EPISODE_MOVES = 100
"""Moves before an episode is cut off (a time-out), unless an env or command is told otherwise:
the tutorial had no limit at all."""

# Actions in the tutorial's order and meaning: (row delta, col delta).
UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
ACTION_NAMES = ("up", "right", "down", "left")
ACTION_DELTAS: tuple[Cell, ...] = ((-1, 0), (0, 1), (1, 0), (0, -1))
ARROWS = ("↑", "→", "↓", "←")

LAYOUTS: dict[str, str] = {
    # The tutorial's maze: start (0, 0), treasure (4, 4), traps (1, 1), (2, 3), (3, 2).
    "seed": """
        S . . . .
        . X . . .
        . . . X .
        . . X . .
        . . . . T
    """,
    # Internal walls force a detour: the straight routes are blocked.
    "walls": """
        S . # . . . .
        . . # . X . .
        . . # . # . .
        . . . . # . .
        # # X . # . .
        . . . . . . #
        . X . # . . T
    """,
    # A wider-than-tall corridor maze.
    "corridor": """
        S . . . # . . . .
        # # # . # . # # .
        . . . . . . # T .
    """,
    # 7x7 with walls and five traps; the shortest path from S takes 12 moves.
    "maze7": """
        S . . # . . .
        . X . # . X .
        . # . . . # .
        . # # X . # .
        . . . . . # .
        # X # # . . .
        . . . . . X T
    """,
    # 9x9 with walls and eight traps; the shortest path from S takes 18 moves.
    "maze9": """
        S . . . # . . . .
        # . X . # . X # .
        . . . . # . . # .
        . X # # # # . # .
        . . . . . X . . .
        # # # X . # # X .
        . . . . . . . . .
        . X # # . # . # X
        . . . . . X . . T
    """,
    # The smallest legal maze.
    "tiny": """
        S .
        . T
    """,
}


@dataclass(frozen=True)
class Layout:
    """A validated rectangular maze. Build one with :func:`parse_layout` or :func:`load_layout`."""

    grid: tuple[str, ...]
    name: str = "custom"

    @property
    def n_rows(self) -> int:
        return len(self.grid)

    @property
    def n_cols(self) -> int:
        return len(self.grid[0])

    @property
    def shape(self) -> Cell:
        return (self.n_rows, self.n_cols)

    def char(self, cell: Cell) -> str:
        return self.grid[cell[0]][cell[1]]

    def cells_of(self, kind: str) -> tuple[Cell, ...]:
        """All cells holding the character ``kind``, in row-major order."""
        return tuple(
            (r, c) for r, row in enumerate(self.grid) for c, ch in enumerate(row) if ch == kind
        )

    @cached_property
    def start(self) -> Cell:
        return self.cells_of(START)[0]

    @cached_property
    def treasure(self) -> Cell:
        return self.cells_of(TREASURE)[0]

    @cached_property
    def traps(self) -> frozenset[Cell]:
        return frozenset(self.cells_of(TRAP))

    @cached_property
    def walls(self) -> frozenset[Cell]:
        return frozenset(self.cells_of(WALL))

    @cached_property
    def free_cells(self) -> tuple[Cell, ...]:
        """Cells a robot can stand on at the start of an episode: not a wall, trap or treasure."""
        return tuple(
            (r, c)
            for r in range(self.n_rows)
            for c in range(self.n_cols)
            if self.grid[r][c] in (START, FREE)
        )

    def in_bounds(self, cell: Cell) -> bool:
        return 0 <= cell[0] < self.n_rows and 0 <= cell[1] < self.n_cols

    def is_open(self, cell: Cell) -> bool:
        """True where the robot may be: inside the grid and not a wall."""
        return self.in_bounds(cell) and self.char(cell) != WALL

    def is_terminal(self, cell: Cell) -> bool:
        return self.char(cell) in (TREASURE, TRAP)

    def move(self, cell: Cell, action: int) -> Cell:
        """The grid transition: the neighbour in ``action``'s direction, or ``cell`` if blocked."""
        dr, dc = ACTION_DELTAS[action]
        target = (cell[0] + dr, cell[1] + dc)
        return target if self.is_open(target) else cell

    def outcome(self, cell: Cell) -> tuple[float, bool]:
        """Reward and termination for arriving in ``cell``: the tutorial's rules."""
        ch = self.char(cell)
        if ch == TREASURE:
            return TREASURE_REWARD, True
        if ch == TRAP:
            return TRAP_REWARD, True
        return MOVE_REWARD, False

    def normalise(self, cell: Cell) -> np.ndarray:
        """The DQN's state: ``(row, col)`` scaled to ``[0, 1]^2`` as float32."""
        return np.array(
            [cell[0] / (self.n_rows - 1), cell[1] / (self.n_cols - 1)], dtype=np.float32
        )

    def denormalise(self, obs: np.ndarray) -> Cell:
        """Inverse of :meth:`normalise`, rounding to the nearest cell."""
        return (
            int(round(float(obs[0]) * (self.n_rows - 1))),
            int(round(float(obs[1]) * (self.n_cols - 1))),
        )

    # --- geometry: the one place where cells meet metres -------------------------------------

    @property
    def extent(self) -> tuple[float, float]:
        """Width (x) and height (y) of the maze floor in metres."""
        return self.n_cols * CELL_SIZE, self.n_rows * CELL_SIZE

    def cell_to_world(self, cell: Cell) -> tuple[float, float]:
        """World ``(x, y)`` of a cell's centre."""
        r, c = cell
        return (
            (c - (self.n_cols - 1) / 2) * CELL_SIZE,
            ((self.n_rows - 1) / 2 - r) * CELL_SIZE,
        )

    def world_to_cell(self, x: float, y: float) -> Cell:
        """The cell whose square contains ``(x, y)``, clipped to the grid."""
        c = math.floor(x / CELL_SIZE + self.n_cols / 2)
        r = math.floor(self.n_rows / 2 - y / CELL_SIZE)
        return min(max(r, 0), self.n_rows - 1), min(max(c, 0), self.n_cols - 1)

    # --- search ------------------------------------------------------------------------------

    def distances_to_treasure(self) -> dict[Cell, int]:
        """BFS moves from every cell that can reach the treasure without touching a trap."""
        return dict(self._distances)

    @cached_property
    def _distances(self) -> dict[Cell, int]:
        dist = {self.treasure: 0}
        queue = deque([self.treasure])
        while queue:
            cell = queue.popleft()
            for dr, dc in ACTION_DELTAS:
                prev = (cell[0] - dr, cell[1] - dc)
                if prev in dist or not self.is_open(prev) or self.is_terminal(prev):
                    continue
                dist[prev] = dist[cell] + 1
                queue.append(prev)
        return dist

    @cached_property
    def optimal_moves(self) -> int:
        """The fewest moves from the start to the treasure (8 on ``seed``)."""
        return self._distances[self.start]

    def optimal_actions(self, cell: Cell) -> tuple[int, ...]:
        """All actions that lie on a shortest trap-free path from ``cell`` to the treasure."""
        return self._optimal_actions.get(cell, ())

    @cached_property
    def _optimal_actions(self) -> dict[Cell, tuple[int, ...]]:
        dist = self._distances
        return {
            cell: tuple(a for a in range(4) if dist.get(self.move(cell, a), -1) == d - 1)
            for cell, d in dist.items()
            if cell != self.treasure
        }

    @cached_property
    def solvable_cells(self) -> tuple[Cell, ...]:
        """The free cells with a trap-free path to the treasure: where optimal is defined."""
        return tuple(c for c in self.free_cells if c in self._distances)

    def __str__(self) -> str:
        return "\n".join(" ".join(row) for row in self.grid)


def parse_layout(text: str, name: str = "custom", source: str = "layout") -> Layout:
    """Parse and validate a text map; raise one clear ``ValueError`` per problem.

    ``source`` names where the text came from (a file path, ``"--layout"``) in error messages.
    """
    lines = [line.strip() for line in text.strip("\n").splitlines()]
    while lines and not lines[0]:
        lines.pop(0)
    while lines and not lines[-1]:
        lines.pop()
    rows = ["".join(line.split()) for line in lines]
    if not rows:
        raise ValueError(f"{source}: the layout is empty; expected rows of {CHARS!r}")
    for r, row in enumerate(rows):
        for c, ch in enumerate(row):
            if ch not in CHARS:
                raise ValueError(
                    f"{source}: unknown character {ch!r} at row {r + 1}, column {c + 1}; "
                    f"expected one of S (start), T (treasure), X (trap), # (wall), . (free)"
                )
    width = len(rows[0])
    for r, row in enumerate(rows):
        if len(row) != width:
            raise ValueError(
                f"{source}: row {r + 1} has {len(row)} cells, expected {width} like row 1 "
                "(the layout must be rectangular)"
            )
    n_rows, n_cols = len(rows), width
    if not (MIN_SIZE <= n_rows <= MAX_SIZE and MIN_SIZE <= n_cols <= MAX_SIZE):
        raise ValueError(
            f"{source}: the layout is {n_rows}x{n_cols}; rows and columns must each be "
            f"between {MIN_SIZE} and {MAX_SIZE}"
        )
    text_all = "".join(rows)
    for kind, label in ((START, "start"), (TREASURE, "treasure")):
        count = text_all.count(kind)
        if count != 1:
            raise ValueError(
                f"{source}: the layout has {count} {kind!r} ({label}) cells, expected exactly 1"
            )
    layout = Layout(grid=tuple(rows), name=name)
    if layout.start not in layout.distances_to_treasure():
        raise ValueError(
            f"{source}: the treasure at {layout.treasure} cannot be reached from the start at "
            f"{layout.start} without crossing a trap or a wall"
        )
    return layout


def load_layout(spec: str | os.PathLike | Layout) -> Layout:
    """A layout from a name in :data:`LAYOUTS`, a text map, or the path of a text file."""
    if isinstance(spec, Layout):
        return spec
    if isinstance(spec, os.PathLike) or (isinstance(spec, str) and spec not in LAYOUTS):
        text = os.fspath(spec)
        if isinstance(spec, os.PathLike) or ("\n" not in text and not _looks_like_map(text)):
            path = Path(text)
            if not path.is_file():
                raise ValueError(
                    f"layout {text!r} is neither a known name ({', '.join(sorted(LAYOUTS))}) "
                    "nor an existing file"
                )
            try:
                content = path.read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as err:
                raise ValueError(f"{path}: cannot read the layout file: {err}") from None
            return parse_layout(content, name=path.stem, source=str(path))
        return parse_layout(text)
    if not isinstance(spec, str):
        raise ValueError(f"layout must be a name, a text map or a path, not {type(spec).__name__}")
    return parse_layout(LAYOUTS[spec], name=spec, source=f"layout {spec!r}")


def _looks_like_map(text: str) -> bool:
    """A one-line map such as ``"S.T"`` uses only map characters and spaces."""
    stripped = text.replace(" ", "")
    return bool(stripped) and all(ch in CHARS for ch in stripped)


COLORS: dict[str, tuple[float, float, float, float]] = {
    FREE: (0.82, 0.80, 0.74, 1.0),
    START: (0.55, 0.75, 0.95, 1.0),
    TREASURE: (1.00, 0.78, 0.10, 1.0),
    TRAP: (0.80, 0.12, 0.10, 1.0),
    WALL: (0.30, 0.32, 0.36, 1.0),
    "robot": (0.15, 0.35, 0.85, 1.0),
}
"""One colour per cell kind (RGBA in [0, 1]), shared by the MJCF scene, pictures and Rerun."""


def check_action(action: object) -> int:
    """Validate a discrete move and return it as an ``int`` in ``0..3``, or raise ``ValueError``."""
    arr = np.asarray(action)
    if arr.ndim > 1 or arr.size != 1 or arr.dtype.kind not in "iu":
        raise ValueError(
            f"action must be one integer in 0..3 (0 up, 1 right, 2 down, 3 left), got {action!r}"
        )
    value = int(arr.item())
    if not 0 <= value < len(ACTION_DELTAS):
        raise ValueError(
            f"action {value} is out of range: expected 0..3 (0 up, 1 right, 2 down, 3 left)"
        )
    return value


def start_cell(layout: Layout, options: dict | None) -> Cell:
    """The episode's first cell: ``options["start_cell"]`` if given (and free), else ``S``."""
    if not options or options.get("start_cell") is None:
        return layout.start
    raw = options["start_cell"]
    try:
        cell = (int(raw[0]), int(raw[1]))
        if len(raw) != 2:
            raise ValueError
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"start_cell must be a (row, col) pair, got {raw!r}") from None
    if cell not in layout.free_cells:
        raise ValueError(
            f"start_cell {cell} is not a free cell of the {layout.shape[0]}x{layout.shape[1]} "
            f"layout {layout.name!r} (walls, traps and the treasure are not allowed)"
        )
    return cell


def reward_terms(layout: Layout, cell: Cell) -> dict[str, float]:
    """The move's reward as named terms that add up to the tutorial's reward."""
    ch = layout.char(cell)
    return {
        "reward_treasure": TREASURE_REWARD if ch == TREASURE else 0.0,
        "reward_trap": TRAP_REWARD if ch == TRAP else 0.0,
        "reward_move": MOVE_REWARD if ch not in (TREASURE, TRAP) else 0.0,
    }


def text_map(
    layout: Layout, robot: Cell | None = None, policy: dict[Cell, int] | None = None
) -> str:
    """The maze as text: ``R`` for the robot, arrows for a policy over the free cells."""
    rows = []
    for r, row in enumerate(layout.grid):
        out = []
        for c, ch in enumerate(row):
            if robot == (r, c):
                ch = "R"
            elif policy is not None and (r, c) in policy and ch in (START, FREE):
                ch = ARROWS[policy[(r, c)]]
            out.append(ch)
        rows.append(" ".join(out))
    return "\n".join(rows)


def picture(layout: Layout, robot: Cell | None = None, pixels_per_cell: int = 48) -> np.ndarray:
    """A flat top-down RGB picture of the grid (uint8), the robot drawn as a disc."""
    p = pixels_per_cell
    img = np.zeros((layout.n_rows * p, layout.n_cols * p, 3), dtype=np.uint8)
    for r, row in enumerate(layout.grid):
        for c, ch in enumerate(row):
            img[r * p : (r + 1) * p, c * p : (c + 1) * p] = np.array(COLORS[ch][:3]) * 255
    img[::p, :] = img[:, ::p] = 60  # grid lines
    if robot is not None:
        yy, xx = np.mgrid[0:p, 0:p]
        disc = (yy - p / 2) ** 2 + (xx - p / 2) ** 2 <= (0.35 * p) ** 2
        r, c = robot
        tile = img[r * p : (r + 1) * p, c * p : (c + 1) * p]
        tile[disc] = np.array(COLORS["robot"][:3]) * 255
    return img
