"""Rerun live views and barrier-field pictures."""
