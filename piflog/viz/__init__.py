"""Rerun views of piflog data: trial replay (`piflog view`), the analysis recording, live views.

Every layout is in :mod:`piflog.viz.blueprints`.
"""
