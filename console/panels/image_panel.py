"""An image panel (pyqtgraph): one ImageItem, orientation labels, a banner, trajectory overlay items.

Pixel convention: the image is row-major (``image[v, u]``) and placed so the *centre* of
pixel (u, v) sits at scene coordinates (u, v) — overlays computed in pixels need no offset.
The view's y axis points down, as image rows do.

What the image is, in words and by its border (21 CFR 1020.32(m): a held image never looks
live): ``set_state("live" | "pending" | "accepted" | "last" | "empty", caption)``.
pyqtgraph's own tools: wheel zooms, drag pans, the histogram beside a large image sets
window/level (kept across frames until ``reset_view``); double-click emits ``activated``
(the stage makes it full screen). ``set_compact`` for the thumbnail strip. GUI thread only.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QEvent, QRectF, Qt, QTimer, Signal
from PySide6.QtWidgets import QFrame, QLabel, QSizePolicy, QVBoxLayout

from console.panels.banner import Banner
from console.panels.trajectory_items import TrajectoryItems

TRAJ_COLOR = (0, 230, 255)
VERDICT_RGB = {"green": (0, 158, 115), "amber": (230, 159, 0), "red": (213, 94, 0)}   # Okabe-Ito
TIP_COLOR = (255, 220, 0)
SCREW_COLORS = {60: (80, 255, 120), 90: (255, 90, 90)}
LABEL_COLOR = (255, 200, 60)
HIST_HZ = 2.0               # the window/level strip's histogram: updates a second at most


STATE_BORDERS = {"live": "3px solid #009E73", "pending": "3px dashed #E69F00",
                 "accepted": "3px solid #56B4E9", "last": "3px solid #8a9099", "empty": "1px solid #2a2e33"}


class ImagePanel(QFrame):
    """Title, image, orientation labels and an optional live trajectory overlay."""

    activated = Signal()

    def __init__(self, title: str, parent=None):
        super().__init__(parent)
        self.setObjectName(f"panel-{title}")
        self.name = title
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.setSpacing(2)
        self.title = QLabel(title, objectName="title")
        lay.addWidget(self.title)
        self.info = QLabel("")
        lay.addWidget(self.info)
        self.banner = Banner()
        # text must never widen a column: the grid gives every panel the same width
        for w in (self.title, self.info, self.banner):
            w.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        lay.addWidget(self.banner)
        self.glw = pg.GraphicsLayoutWidget()
        self.glw.setBackground((10, 10, 12))
        self.glw.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        lay.addWidget(self.glw, 1)
        self.vb = self.glw.addViewBox(lockAspect=True, invertY=True, enableMenu=False)
        self.image_item = pg.ImageItem(axisOrder="row-major")
        self.image_item.setZValue(0)
        self.vb.addItem(self.image_item)
        self.hist = pg.HistogramLUTItem(image=self.image_item, orientation="vertical")
        self.hist.axis.hide()                      # a slim window/level strip, not a plot
        self.hist.gradient.hide()
        self.hist.setMaximumWidth(26)
        self.glw.addItem(self.hist)
        self.hist.sigLevelChangeFinished.connect(self._levels_set)
        # the strip's histogram follows the image at most HIST_HZ times a second: a live preview
        # changes 30 times a second and every histogram costs the GUI thread a sort of the image
        self.image_item.sigImageChanged.disconnect(self.hist.imageChanged)
        self._hist_timer = QTimer(self)
        self._hist_timer.setSingleShot(True)
        self._hist_timer.timeout.connect(self._hist_tick)
        self._hist_dirty = False
        self._setting = False
        self._user_levels = None
        self._state, self._compact, self._scale = "empty", False, 1.0
        self.glw.viewport().installEventFilter(self)
        self._shape: tuple[int, int] | None = None          # the scene's pixel grid (H, W)
        self._rect: tuple | None = None                      # the image's shape and the grid it covers
        self._labels = {k: self._text_item(k) for k in ("top", "bottom", "left", "right")}
        self._make_overlay_items()
        self._style()

    # -- what it is, how big -------------------------------------------------------------
    def set_state(self, state: str, caption: str | None = None) -> None:
        """The image's standing in words (title) and border: live, pending, accepted, last, empty."""
        self._state = state
        if caption is not None and caption != self.title.text():
            self.title.setText(caption)
            self._fit_title()
        self._style()

    def set_compact(self, compact: bool, hist: str | None = None) -> None:
        """Thumbnail (strip) or large: small type in a thumbnail. ``hist``: the window/level
        strip "always" shown, shown on "hover", or "never" (default: never in a thumbnail)."""
        self._compact = bool(compact)
        self._hist_mode = hist or ("never" if compact else "always")
        self.hist.setVisible(self._hist_mode == "always")
        self.info.setVisible(not self._compact)
        self._style()

    def enterEvent(self, ev):
        if getattr(self, "_hist_mode", "") == "hover":
            self.hist.setVisible(True)
        super().enterEvent(ev)

    def leaveEvent(self, ev):
        if getattr(self, "_hist_mode", "") == "hover":
            self.hist.setVisible(False)
        super().leaveEvent(ev)

    def set_scale(self, scale: float) -> None:
        self._scale = max(0.6, float(scale))
        self._style()

    def resizeEvent(self, ev):
        super().resizeEvent(ev)
        self._fit_title()

    def _fit_title(self) -> None:
        """The caption in the largest type (up to the scale's) that fits the panel's width."""
        f = self.title.font()
        k = self._scale * (0.55 if self._compact else 1.0)
        size = int(round(32 * k))
        room = max(40, self.width() - 16)
        while size > 11:
            f.setPixelSize(size)
            if pg.QtGui.QFontMetrics(f).horizontalAdvance(self.title.text()) <= room:
                break
            size -= 1
        if size != getattr(self, "_title_px", None):
            self._title_px = size
            self.title.setStyleSheet(f"font-size: {size}px; font-weight: 800;")

    def _style(self) -> None:
        """Border, type sizes: style sheets re-style the widget tree, so only when they
        change, and the type only when the scale does (a new shot changes the border alone)."""
        k = self._scale * (0.55 if self._compact else 1.0)
        if self._state != getattr(self, "_styled_state", None):
            self._styled_state = self._state
            self.setStyleSheet(f"ImagePanel {{ border: {STATE_BORDERS.get(self._state, STATE_BORDERS['empty'])};"
                               " border-radius: 6px; }")
        if round(k, 3) == getattr(self, "_styled_k", None):
            return
        self._styled_k = round(k, 3)
        self._fit_title()
        self.info.setStyleSheet(f"color: #b8bdc3; font-size: {int(round(20 * k))}px;")
        self.banner.setStyleSheet(f"font-size: {max(11, int(round(22 * k)))}px; padding: {int(round(6 * k))}px;")
        font = pg.QtGui.QFont("Sans", max(9, int(round(20 * k))), pg.QtGui.QFont.Weight.Bold)
        for t in self._labels.values():
            t.setFont(font)

    def eventFilter(self, obj, ev):
        if ev.type() == QEvent.Type.MouseButtonDblClick:
            self.activated.emit()
            return True
        return super().eventFilter(obj, ev)

    def _levels_set(self) -> None:
        if not self._setting:                  # the operator dragged the window/level strip
            self._user_levels = tuple(self.hist.getLevels())

    def reset_view(self) -> None:
        """Whole image in view, window/level back to the display's."""
        self._user_levels = None
        self.image_item.setLevels((0, 255))
        if self._shape is not None:
            h, w = self._shape
            self.vb.setRange(QRectF(-0.5, -0.5, w, h), padding=0.02)

    # -- items -------------------------------------------------------------------------
    def _text_item(self, edge):
        anchor = {"top": (0.5, 0), "bottom": (0.5, 1), "left": (0, 0.5), "right": (1, 0.5)}[edge]
        t = pg.TextItem("", color=LABEL_COLOR, anchor=anchor)
        t.setFont(pg.QtGui.QFont("Sans", 16, pg.QtGui.QFont.Weight.Bold))
        t.setZValue(30)
        self.vb.addItem(t)
        return t

    def _make_overlay_items(self):
        self.trajectory = TrajectoryItems(self.vb, TRAJ_COLOR, TIP_COLOR, SCREW_COLORS)

    # -- content -----------------------------------------------------------------------
    def set_image(self, img: np.ndarray, levels=(0, 255), extent: tuple[int, int] | None = None):
        """Show an (H, W) image (uint8 display values, or float with ``levels``); a window /
        level the operator set on the histogram stays. ``extent`` (H, W): the pixel grid the
        image covers when it is a coarser rendering of the same field (the live preview while
        the C-arm moves): the view, its zoom and the labels stay where they are."""
        h, w = img.shape[:2]
        H, W = extent or (h, w)
        lv = tuple(float(x) for x in (self._user_levels or levels))
        self.image_item.setImage(img, levels=lv, autoLevels=False)
        # the strip's region sets the levels too: keep it in step, but touch it (and the view's
        # geometry below) only on a change: each touch repaints the strip and re-lays the view,
        # at the live preview's 30-60 frames a second
        if tuple(float(x) for x in self.hist.getLevels()) != lv:
            self._programmatic(self.hist.setLevels, *lv)
        self._hist_due()
        if self._rect != (h, w, H, W):
            self._rect = (h, w, H, W)
            self.image_item.setRect(QRectF(-0.5, -0.5, W, H))
        if self._shape != (H, W):
            self._shape = (H, W)
            self.vb.setRange(QRectF(-0.5, -0.5, W, H), padding=0.02)
            self._place_labels()

    def _hist_due(self) -> None:
        """The histogram in the next event-loop turn (not the one that paints the new image:
        a 768² shot's histogram and its first paint in one turn froze the GUI ~25 ms) if none
        was drawn in the last 1/HIST_HZ s, else when that ends."""
        self._hist_dirty = True
        if not self._hist_timer.isActive():
            self._hist_timer.start(0)

    def _programmatic(self, fn, *args, **kw) -> None:
        """Call ``fn`` without taking the strip's region for a window/level the operator set."""
        self._setting = True
        try:
            fn(*args, **kw)
        finally:
            self._setting = False

    def _hist_tick(self) -> None:
        if self._hist_dirty:
            self._hist_dirty = False
            self._programmatic(self.hist.imageChanged, autoLevel=False)
            self._hist_timer.start(int(1000 / HIST_HZ))     # the next one no sooner than this

    def clear_image(self):
        self.image_item.clear()
        self._hist_due()
        self.set_orientation(None)
        self.set_state("empty")

    def has_image(self) -> bool:
        return self.image_item.image is not None

    def _place_labels(self):
        if self._shape is None:
            return
        h, w = self._shape
        pos = {"top": ((w - 1) / 2, 0), "bottom": ((w - 1) / 2, h - 1),
               "left": (0, (h - 1) / 2), "right": (w - 1, (h - 1) / 2)}
        for k, t in self._labels.items():
            t.setPos(*pos[k])

    def set_orientation(self, labels: dict | None):
        for k, t in self._labels.items():
            text = labels.get(k, "") if labels else ""
            if text != t.toPlainText():          # unchanged text: no re-layout, no repaint
                t.setText(text)

    def orientation(self) -> dict:
        return {k: t.toPlainText() for k, t in self._labels.items()}

    def set_banner(self, text: str | None, level: str = "error"):
        self.banner.say(text, level)

    def set_overlay(self, ov, tick_px: float = 6.0, colour: str | None = None):
        """Draw (or hide, None) the live trajectory: an ``engine.augmentation.TrajectoryOverlay``
        in pixels of the shown image, computed by the engine; cheap enough for tracker rate.
        ``colour``: the live assessment's verdict colour ("green" | "amber" | "red"; None: cyan)."""
        self.trajectory.set_colour(VERDICT_RGB.get(colour, TRAJ_COLOR))
        if ov is None or not ov.visible:
            self.trajectory.hide()
            return
        ok = np.all(np.isfinite(ov.ticks_uv), axis=1) & np.all(np.isfinite(ov.ticks_normal), axis=1)
        t, n = ov.ticks_uv[ok], ov.ticks_normal[ok]
        long_tick = (np.round(ov.ticks_s[ok]) % 50 == 0)[:, None]
        half = tick_px * np.where(long_tick, 1.8, 1.0)
        seg = np.empty((2 * len(t), 2))
        seg[0::2] = t - n * half
        seg[1::2] = t + n * half
        screws = {L: (uv if uv is not None and np.all(np.isfinite(uv)) else None)
                  for L in SCREW_COLORS for uv in [ov.screw_ends.get(L)]}
        ends = list(screws.values())
        # seen end-on (teardrop view) the marks coincide: draw them, but not their numbers
        apart = all(e is not None for e in ends) and float(np.linalg.norm(np.subtract(*ends[:2]))) > 25.0
        self.trajectory.show(ov.axis, seg, ov.tip, screws, numbered=apart)

    def overlay_visible(self) -> bool:
        return self.trajectory.visible()

    def overlay_axis(self) -> np.ndarray | None:
        """The trajectory's axis as drawn now, (N, 2) image pixels; None when hidden."""
        return self.trajectory.axis_points()
