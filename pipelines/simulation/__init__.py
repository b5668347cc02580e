"""Synthetic robot logs with exact ground truth (``scanloc simulate``)."""
