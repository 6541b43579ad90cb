"""Writes to widgets that skip what is already on screen.

``QLabel.setText`` with the same text still re-lays the label out and repaints it, and
``setStyleSheet`` with the same sheet re-polishes the widget's whole subtree; read-outs fed
at tracker rate (30-60 times a second) would spend the GUI thread on that. GUI thread only.
"""

from __future__ import annotations


def set_text(label, text: str) -> None:
    """``label.setText(text)`` unless it already says that."""
    if label.text() != text:
        label.setText(text)


def set_style(widget, sheet: str) -> None:
    """``widget.setStyleSheet(sheet)`` unless it already has that sheet."""
    if widget.styleSheet() != sheet:
        widget.setStyleSheet(sheet)
