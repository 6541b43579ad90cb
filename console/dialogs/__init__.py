"""Dialogs of the console (non-modal: the procedure never waits on one)."""
