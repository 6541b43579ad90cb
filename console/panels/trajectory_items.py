"""The live trajectory drawn on a shot: plain Qt graphics items, painted in C++.

The overlay moves at up to 30 Hz on up to four large shot panels at once. pyqtgraph's
``PlotDataItem`` and ``ScatterPlotItem`` paint in Python and each change re-asks the view for
its children's bounds (measured: ~10 ms of GUI thread a paint of four panels, mostly in
``ScatterPlotItem.paint/boundingRect`` and the bounds); a ``QGraphicsPathItem`` per polyline
and markers that ignore the view's zoom (``ItemIgnoresTransformations``: a 14 px tip stays
14 px at any zoom) do the same in C++, and are added with ``ignoreBounds`` so the overlay never
moves the view. Points are scene coordinates = image pixels (u, v) (see ``image_panel``).
An update that moves nothing by a quarter of an image pixel or more repaints nothing.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPointF
from PySide6.QtGui import QFont, QPainterPath
from PySide6.QtWidgets import (QGraphicsEllipseItem, QGraphicsItem, QGraphicsPathItem, QGraphicsRectItem,
                               QGraphicsSimpleTextItem)

SAME_PX = 0.25          # an overlay that moved less than this (image pixels) is not redrawn
TIP_PX, SCREW_PX = 14, 16


def _path(xy: np.ndarray, connect: str) -> QPainterPath:
    if len(xy) == 0:
        return QPainterPath()
    return pg.arrayToQPath(np.asarray(xy[:, 0], float), np.asarray(xy[:, 1], float), connect=connect)


def _fixed_size(item: QGraphicsItem) -> QGraphicsItem:
    item.setFlag(QGraphicsItem.GraphicsItemFlag.ItemIgnoresTransformations, True)
    return item


class TrajectoryItems:
    """Axis, 10 mm ticks, tip and screw-length marks (with their numbers) in one view box."""

    def __init__(self, vb, rgb, tip_rgb, screw_rgb: dict[int, tuple], z: float = 10.0):
        self.axis = QGraphicsPathItem()
        self.ticks = QGraphicsPathItem()
        self.tip = _fixed_size(QGraphicsEllipseItem(-TIP_PX / 2, -TIP_PX / 2, TIP_PX, TIP_PX))
        self.tip.setPen(pg.mkPen("k", width=1))
        self.tip.setBrush(pg.mkBrush(tip_rgb))
        self.screws, self.numbers = {}, {}
        font = QFont("Sans", 13, QFont.Weight.Bold)
        for L, c in screw_rgb.items():
            mark = _fixed_size(QGraphicsRectItem(-SCREW_PX / 2, -SCREW_PX / 2, SCREW_PX, SCREW_PX))
            mark.setPen(pg.mkPen(c, width=3))
            num = QGraphicsSimpleTextItem(f"{L}", mark)    # a child: placed in the mark's pixels
            num.setFont(font)
            num.setBrush(pg.mkBrush(c))
            num.setPen(pg.mkPen("k", width=0.5))
            num.setPos(SCREW_PX / 2 + 2, -SCREW_PX / 2 - num.boundingRect().height())
            self.screws[L], self.numbers[L] = mark, num
        self._all = [self.axis, self.ticks, self.tip, *self.screws.values()]
        for k, it in enumerate(self._all):
            it.setZValue(z + k)
            vb.addItem(it, ignoreBounds=True)
        self._rgb = None
        self.set_colour(rgb)
        self._drawn: tuple | None = None          # what is on screen: (axis, ticks, tip, screws)
        self._shown = True
        self.hide()

    def set_colour(self, rgb) -> None:
        if rgb != self._rgb:
            self._rgb = rgb
            self.axis.setPen(pg.mkPen(rgb, width=3))
            self.ticks.setPen(pg.mkPen(rgb, width=2))

    def visible(self) -> bool:
        return self._shown

    def axis_points(self) -> np.ndarray | None:
        """The axis polyline drawn now (image pixels), None when hidden."""
        return None if not self._shown or self._drawn is None else self._drawn[0]

    def hide(self) -> None:
        if self._shown:
            self._shown = False
            for it in self._all:
                it.setVisible(False)

    def show(self, axis: np.ndarray, ticks: np.ndarray, tip, screws: dict, numbered: bool) -> None:
        """``axis`` (N, 2) polyline (NaN rows break it), ``ticks`` (2M, 2) segment ends in
        pairs, ``tip`` (u, v), ``screws`` {length: (u, v) or None}; ``numbered``: the screw
        marks carry their lengths (not when they coincide, seen end-on)."""
        tip = np.asarray(tip, float)
        new = (np.asarray(axis, float), np.asarray(ticks, float), tip,
               {L: (None if uv is None else np.asarray(uv, float)) for L, uv in screws.items()}, bool(numbered))
        if self._shown and self._drawn is not None and _same(self._drawn, new):
            return
        self._drawn = new
        self.axis.setPath(_path(new[0], "finite"))
        self.ticks.setPath(_path(new[1], "pairs"))
        self.tip.setPos(QPointF(*tip))
        for L, mark in self.screws.items():
            uv = new[3].get(L)
            vis = uv is not None
            mark.setVisible(vis)
            self.numbers[L].setVisible(vis and new[4])
            if vis:
                mark.setPos(QPointF(*uv))
        if not self._shown:
            self._shown = True
            for it in (self.axis, self.ticks, self.tip):
                it.setVisible(True)


def _same(a: tuple, b: tuple) -> bool:
    """Two drawings no quarter-pixel apart (same shapes, same marks shown)."""
    if a[4] != b[4] or a[0].shape != b[0].shape or a[1].shape != b[1].shape or a[3].keys() != b[3].keys():
        return False
    pairs = [(a[0], b[0]), (a[1], b[1]), (a[2], b[2])]
    for L in a[3]:
        if (a[3][L] is None) != (b[3][L] is None):
            return False
        if a[3][L] is not None:
            pairs.append((a[3][L], b[3][L]))
    for x, y in pairs:
        fx, fy = np.isfinite(x), np.isfinite(y)
        if not np.array_equal(fx, fy):
            return False
        if fx.any() and float(np.max(np.abs(x[fx] - y[fx]))) >= SAME_PX:
            return False
    return True
