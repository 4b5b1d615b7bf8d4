"""Codes, constants and the array layout of the team-mode game.

The integer codes are the reference's (docs/PROTOCOL.md#codes and docs/PROTOCOL.md#constants);
the layout constants say which column of the packed state arrays holds which
field, so the compiled kernels and the Python side agree on one definition.
"""

from __future__ import annotations

BOARD_SIZE = 11
NUM_AGENTS = 4
NUM_CELLS = BOARD_SIZE * BOARD_SIZE

# Board item codes (docs/PROTOCOL.md#codes).
PASSAGE = 0
RIGID = 1
WOOD = 2
BOMB = 3
FLAMES = 4
FOG = 5
EXTRA_BOMB = 6
INCR_RANGE = 7
KICK = 8
AGENT_DUMMY = 9
AGENT0 = 10  # agent i is drawn as AGENT0 + i

ITEM_NAMES = {
    PASSAGE: "passage",
    RIGID: "rigid",
    WOOD: "wood",
    BOMB: "bomb",
    FLAMES: "flames",
    FOG: "fog",
    EXTRA_BOMB: "extra_bomb",
    INCR_RANGE: "incr_range",
    KICK: "kick",
    AGENT_DUMMY: "agent_dummy",
    10: "agent0",
    11: "agent1",
    12: "agent2",
    13: "agent3",
}

# Actions (docs/PROTOCOL.md#codes); the movement actions double as bomb directions.
STOP = 0
UP = 1
DOWN = 2
LEFT = 3
RIGHT = 4
LAY_BOMB = 5
NUM_ACTIONS = 6
ACTION_NAMES = ("stop", "up", "down", "left", "right", "bomb")

# Results (docs/PROTOCOL.md#codes).
RESULT_WIN = 0
RESULT_LOSS = 1
RESULT_TIE = 2
RESULT_INCOMPLETE = 3
RESULT_NAMES = {RESULT_WIN: "Win", RESULT_LOSS: "Loss", RESULT_TIE: "Tie", RESULT_INCOMPLETE: "Incomplete"}
NO_WINNER = -1  # `winner` of a tie or a running game; otherwise the winning team 0 or 1

# Constants of PommeTeamCompetition-v0 (docs/PROTOCOL.md#constants).
NUM_RIGID = 36
NUM_WOOD = 36
NUM_ITEMS = 20
VIEW_RADIUS = 4
MAX_STEPS = 800
START_AMMO = 1
START_BLAST = 2
BOMB_LIFE = 10
FLAME_LIFE = 2
MAX_AMMO = 10
MAX_BLAST_PARTIAL = 4  # the engine caps IncrRange at the view radius (quirk Q10)
MAX_BLAST_FULL = 10  # PommeTeam-v0 (full observability)
START_POSITIONS = ((1, 1), (9, 1), (9, 9), (1, 9))

GAME_ENV_NAME = "pommerman.envs.v0:Pomme"
GAME_TYPE_TEAM = 2

# Packed agent table: int8[B, 4, AGENT_FIELDS].
A_ROW = 0
A_COL = 1
A_ALIVE = 2
A_AMMO = 3
A_BLAST = 4
A_KICK = 5
AGENT_FIELDS = 6

# Packed bomb table: int8[B, MAX_BOMBS, BOMB_FIELDS] with a count per game; rows
# 0..count-1 are the reference's bomb list in order. One bomb per cell at most,
# so a table as large as the board holds every legal state.
B_ROW = 0
B_COL = 1
B_BOMBER = 2
B_LIFE = 3
B_BLAST = 4
B_DIR = 5  # 0 = stationary, else UP/DOWN/LEFT/RIGHT
BOMB_FIELDS = 6
MAX_BOMBS = NUM_CELLS

# Packed flame list: int8[B, MAX_FLAMES, FLAME_FIELDS] with a count per game, in
# the reference's list order (oldest first). Explosions mark a cell at most once
# per step and flames live three steps, so a cell holds at most one flame of
# each life (loading refuses states that break this) and three in all.
F_ROW = 0
F_COL = 1
F_LIFE = 2
FLAME_FIELDS = 3
MAX_FLAMES = 3 * NUM_CELLS

# What each agent did in a step (StepResult.events, int8[B, 4, NUM_EVENTS]).
EV_LAID_BOMB = 0
EV_KICKED_BOMB = 1  # moved into a bomb's cell and sent it rolling
EV_PICKED_EXTRA_BOMB = 2
EV_PICKED_INCR_RANGE = 3
EV_PICKED_KICK = 4
EV_DIED_IN_BLAST = 5  # inside an explosion of this step
EV_DIED_IN_FLAMES = 6  # ended the step on a flame that was already burning
NUM_EVENTS = 7
EVENT_NAMES = (
    "laid_bomb", "kicked_bomb", "picked_extra_bomb", "picked_incr_range", "picked_kick", "died_in_blast",
    "died_in_flames",
)  # fmt: skip

# Mersenne Twister state per game (CPython's `random`, see rng.py).
MT_N = 624
