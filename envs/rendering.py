"""Headless rendering of the double pendulum to RGB arrays (Pillow), and a window for render_mode="human"."""

from __future__ import annotations

import numpy as np

__all__ = ["draw_frame", "HumanViewer"]


def draw_frame(joints: np.ndarray, trail: list, force: np.ndarray, length: float, size: int = 500) -> np.ndarray:
    """One frame: links, joints, tip trail and the current push as a red arrow.

    Args: joints ``(3, 2)`` world positions of joint 1, joint 2 and the tip (m); trail: recent tip positions;
    force ``(2,)`` push on the tip (N); length: l1 + l2 (m). Returns ``(size, size, 3)`` uint8.
    """
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (size, size), (255, 255, 255))
    d = ImageDraw.Draw(img)
    scale = size / (2.4 * length)
    px = lambda p: (size / 2 + p[0] * scale, size / 2 - p[1] * scale)
    d.line([px((-1.2 * length, 0.0)), px((1.2 * length, 0.0))], fill=(200, 200, 200), width=1)
    top = px((0.0, length))
    r = 0.1 * length * scale
    d.ellipse([top[0] - r, top[1] - r, top[0] + r, top[1] + r], outline=(0, 170, 0), width=2)  # target zone
    if len(trail) > 1:
        d.line([px(p) for p in trail], fill=(120, 160, 255), width=2)
    pts = [px(p) for p in joints]
    d.line(pts[:2], fill=(0, 76, 153), width=max(3, size // 60))
    d.line(pts[1:], fill=(0, 128, 204), width=max(3, size // 60))
    for x, y in pts:
        k = max(3, size // 80)
        d.ellipse([x - k, y - k, x + k, y + k], fill=(40, 40, 40))
    f = np.asarray(force, dtype=float)
    if np.linalg.norm(f) > 1e-9:
        tip = np.asarray(joints[-1], dtype=float)
        end = tip + 0.15 * length * f / max(np.linalg.norm(f), 1.0) * min(np.linalg.norm(f), 5.0) / 2
        d.line([px(tip), px(end)], fill=(220, 30, 30), width=3)
        e = np.array(px(end))
        d.ellipse([e[0] - 4, e[1] - 4, e[0] + 4, e[1] + 4], fill=(220, 30, 30))
    return np.asarray(img)


class HumanViewer:
    """A matplotlib window that shows frames (render_mode="human"); needs a display."""

    def __init__(self, fps: float):
        import matplotlib.pyplot as plt

        self.plt, self.fps = plt, fps
        self.fig = self.im = None

    def show(self, frame: np.ndarray) -> None:
        """Draw an ``(H, W, 3)`` uint8 frame in the window (opened on the first call)."""
        if self.fig is None:
            self.plt.ion()
            self.fig, ax = self.plt.subplots()
            ax.axis("off")
            self.im = ax.imshow(frame)
        else:
            self.im.set_data(frame)
        self.plt.pause(1.0 / self.fps)

    def close(self) -> None:
        """Close the window, if open."""
        if self.fig is not None:
            self.plt.close(self.fig)
            self.fig = None
