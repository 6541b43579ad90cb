"""Non-modal windows the console opens (set-up wizards, planning, Register from X-rays): shown with
``show()``, never ``exec()``; the procedure never waits on one."""
