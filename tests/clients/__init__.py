"""Tests of the Python SDK (clients/python) and the remote CLI commands."""
