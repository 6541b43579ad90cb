"""Non-modal windows the console opens from its menu (the set-up wizards)."""
