"""Drawing: reads a world snapshot, never writes state. Imported lazily (needs pygame).

Frames show the arena, walls, static obstacles (grey), moving obstacles (orange) with their
velocity, robots (coloured rectangles with a heading tick), goals (crosses in the robot's
colour), traces of the episode so far, and optionally lidar rays.
"""

from __future__ import annotations

import numpy as np

from panelnav.envs.snapshot import WorldSnapshot

_BACKGROUND = (250, 250, 248)
_ARENA = (235, 238, 242)
_STATIC = (110, 115, 125)
_WALL = (70, 75, 85)
_MOVING = (235, 140, 40)
_PALETTE = [
    (31, 119, 180),
    (214, 39, 40),
    (44, 160, 44),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (23, 190, 207),
    (188, 189, 34),
    (127, 127, 127),
    (255, 127, 14),
]


def robot_colour(index: int) -> tuple[int, int, int]:
    """The colour robot ``index`` is drawn in (shared with the plots)."""
    return _PALETTE[index % len(_PALETTE)]


class Renderer:
    """Draws snapshots into frames.

    Args:
        bounds: arena (x_min, y_min, x_max, y_max), metres; the view adds a 5 % margin.
        width_px: frame width, pixels.
        human: open a window and show each frame in it.
        fps: frame rate of the window, frames per second.
    """

    def __init__(
        self,
        bounds: tuple[float, float, float, float],
        width_px: int = 640,
        human: bool = False,
        fps: int = 10,
    ) -> None:
        try:
            import pygame
        except ImportError as error:  # pragma: no cover - depends on the install
            raise ImportError("rendering needs pygame: pip install 'panelnav[render]'") from error
        self._pygame = pygame
        x0, y0, x1, y1 = bounds
        margin = 0.05 * max(x1 - x0, y1 - y0)
        self.view = (x0 - margin, y0 - margin, x1 + margin, y1 + margin)
        self.scale = width_px / (self.view[2] - self.view[0])
        self.width = int(width_px)
        self.height = round((self.view[3] - self.view[1]) * self.scale)
        self.human = human
        self.fps = fps
        self._window = None
        self._clock = None
        if human:
            pygame.display.init()
            self._window = pygame.display.set_mode((self.width, self.height))
            pygame.display.set_caption("panelnav")
            self._clock = pygame.time.Clock()
        self.surface = pygame.Surface((self.width, self.height))

    def to_pixels(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 2) in metres to pixel coordinates (..., 2), y pointing down."""
        points = np.asarray(points, dtype=float)
        x = (points[..., 0] - self.view[0]) * self.scale
        y = (self.view[3] - points[..., 1]) * self.scale
        return np.stack([x, y], axis=-1)

    def _polygon(self, polygon: np.ndarray, colour: tuple[int, int, int], width: int = 0) -> None:
        self._pygame.draw.polygon(self.surface, colour, self.to_pixels(polygon).tolist(), width)

    def draw(
        self,
        snapshot: WorldSnapshot,
        trace: np.ndarray | None = None,
        lidar: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray | None:
        """Draw one frame.

        Args:
            snapshot: the state to draw.
            trace: (T, n, 2) past robot positions, metres, or None.
            lidar: (ray angles in the robot frame (R,), ranges (n, R)) to draw rays, or None.

        Returns:
            The (H, W, 3) uint8 frame, or None in human mode.
        """
        pygame = self._pygame
        surface = self.surface
        surface.fill(_BACKGROUND)
        x0, y0, x1, y1 = snapshot.arena
        self._polygon(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), _ARENA)
        for wall in snapshot.wall_polygons:
            self._polygon(wall, _WALL)
        for polygon in snapshot.static_polygons:
            self._polygon(polygon, _STATIC)
        for polygon, velocity in zip(
            snapshot.moving_polygons, snapshot.moving_velocities, strict=True
        ):
            self._polygon(polygon, _MOVING)
            centre = polygon.mean(axis=0)
            tip = centre + 5.0 * velocity  # where it will be in 5 s
            pygame.draw.line(surface, _MOVING, *self.to_pixels(np.stack([centre, tip])).tolist(), 2)
        radius_px = max(3, int(0.04 * self.scale))
        for i, goal in enumerate(snapshot.goals):
            gx, gy = self.to_pixels(goal)
            colour = robot_colour(i)
            pygame.draw.line(
                surface,
                colour,
                (gx - radius_px, gy - radius_px),
                (gx + radius_px, gy + radius_px),
                2,
            )
            pygame.draw.line(
                surface,
                colour,
                (gx - radius_px, gy + radius_px),
                (gx + radius_px, gy - radius_px),
                2,
            )
        if trace is not None and len(trace) > 1:
            pixels = self.to_pixels(trace)
            for i in range(pixels.shape[1]):
                pygame.draw.lines(surface, robot_colour(i), False, pixels[:, i].tolist(), 1)
        if lidar is not None:
            angles, ranges = lidar
            for i, (position, heading) in enumerate(
                zip(snapshot.positions, snapshot.headings, strict=True)
            ):
                directions = np.column_stack([np.cos(heading + angles), np.sin(heading + angles)])
                ends = position + ranges[i][:, None] * directions
                start = self.to_pixels(position).tolist()
                for end in self.to_pixels(ends).tolist():
                    pygame.draw.line(surface, (200, 200, 210), start, end, 1)
        for i, polygon in enumerate(snapshot.robot_polygons):
            colour = robot_colour(i)
            fill = colour if snapshot.active[i] else tuple(int(0.5 * c + 127) for c in colour)
            self._polygon(polygon, fill)
            self._polygon(polygon, (20, 20, 20), 1)
            front = polygon[[0, 1]].mean(axis=0)
            centre = snapshot.positions[i]
            pygame.draw.line(
                surface, (20, 20, 20), *self.to_pixels(np.stack([centre, front])).tolist(), 2
            )
        if self.human:
            self._window.blit(surface, (0, 0))
            pygame.event.pump()
            pygame.display.flip()
            self._clock.tick(self.fps)
            return None
        return np.transpose(pygame.surfarray.array3d(surface), (1, 0, 2)).copy()

    def close(self) -> None:
        """Close the window, if one is open."""
        if self._window is not None:
            self._pygame.display.quit()
            self._window = None
