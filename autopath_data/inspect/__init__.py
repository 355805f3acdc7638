"""Inspection: the ``autopath-data`` CLI, its pictures and reports."""
