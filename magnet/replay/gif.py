"""A replay as an animated GIF (matplotlib animation, Pillow writer).

Each frame is the engine's RGB picture of the board (`render_rgb`) with the
step counter above it and every agent's ammo, blast strength and kick below.
"""

from __future__ import annotations

from pathlib import Path

from ..pommerman.constants import A_ALIVE, A_AMMO, A_BLAST, A_KICK
from ..pommerman.render import render_rgb
from .record import Replay


def _status(replay: Replay, k: int) -> str:
    agents = replay.states[k].agents
    lines = []
    for i in range(4):
        name = replay.agents[i]
        if not agents[i, A_ALIVE]:
            lines.append(f"{i} {name}: dead")
        else:
            kick = "kick" if agents[i, A_KICK] else "no kick"
            lines.append(f"{i} {name}: ammo {agents[i, A_AMMO]}, blast {agents[i, A_BLAST]}, {kick}")
    return "\n".join(lines)


def save_gif(
    replay: Replay, path: str | Path, *, fps: float = 8, cell_px: int = 24, every: int = 1, dpi: int = 100
) -> Path:
    """Write states 0, every, 2*every, ... (and always the last) as a GIF at `fps` frames per second."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.figure import Figure

    if int(every) < 1:
        raise ValueError(f"every must be at least 1, got {every}")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    frames = list(range(0, replay.steps + 1, int(every)))
    if frames[-1] != replay.steps:
        frames.append(replay.steps)
    fig = Figure(figsize=(4.2, 5.0), dpi=dpi)
    ax = fig.add_axes((0.04, 0.16, 0.92, 0.77))
    ax.set_axis_off()
    image = ax.imshow(render_rgb(replay.states[0].board, cell_px), interpolation="nearest")
    title = fig.text(0.5, 0.965, "", ha="center", va="top", fontsize=10, family="monospace")
    status = fig.text(0.04, 0.145, "", ha="left", va="top", fontsize=7, family="monospace")

    def frame(k: int):
        image.set_data(render_rgb(replay.states[k].board, cell_px))
        title.set_text(f"step {replay.states[k].step_count}  ({k} / {replay.steps})")
        status.set_text(_status(replay, k))
        return image, title, status

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    animation = FuncAnimation(fig, frame, frames=frames, blit=False)
    animation.save(str(path), writer=PillowWriter(fps=fps), dpi=dpi)
    return path
