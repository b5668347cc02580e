"""Reading robot logs and reading/writing scanloc's result files.

This package knows nothing of the estimators in ``pipelines`` nor of the CLI.
"""
