"""Non-modal windows the console opens from its menu (set-up wizards, planning): the procedure never waits on one."""
