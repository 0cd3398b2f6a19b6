"""Regressor: image -> relative 6-DoF pose (thesis §3.5, SPEC §6)."""
