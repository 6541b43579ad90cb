"""Peers that behave like the real devices a lab wires up (test rigs, not product code)."""
