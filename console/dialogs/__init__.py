"""Non-modal dialogs of the console (shown with ``show()``, never ``exec()``)."""
