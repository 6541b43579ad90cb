"""Whole-window screenshots with the 3D view's current frame."""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QPoint
from PySide6.QtGui import QImage, QPainter
from PySide6.QtWidgets import QWidget


def grab_window(window: QWidget, vtk_views=()) -> QImage:
    """Grab ``window``, each 3D view painted with a frame rendered now (its widget shows the
    last frame the scene thread sent, which may be one change behind)."""
    pix = window.grab()
    img = pix.toImage().convertToFormat(QImage.Format.Format_RGB888)
    painter = QPainter(img)
    ratio = pix.devicePixelRatio()
    for view in vtk_views:
        if not view.isVisible():
            continue
        try:
            a = view.pixels()
        except (TimeoutError, RuntimeError, AttributeError):
            continue                           # no scene thread (unavailable): the panel says so
        h, wd, _ = a.shape
        q = QImage(a.data, wd, h, 3 * wd, QImage.Format.Format_RGB888).copy()
        top_left = view.mapTo(window, QPoint(0, 0))
        target = q.scaled(int(view.width() * ratio), int(view.height() * ratio))
        painter.drawImage(QPoint(int(top_left.x() * ratio), int(top_left.y() * ratio)), target)
    painter.end()
    return img


def save_screenshot(window: QWidget, path, vtk_views=()) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not grab_window(window, vtk_views).save(str(p)):
        raise OSError(f"could not write screenshot {p}")
    return p
