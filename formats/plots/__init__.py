"""Matplotlib figures for people: labelled axes with units, legends, ground truth alongside.

Everything renders with the non-interactive Agg backend and is written atomically.
"""
