"""Metrics, tables, plots and reports; used by every stage, imports none of them."""
